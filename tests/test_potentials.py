"""The potentials (metadeform.potentials; docs/paper.md, section 4), measured through the core and
against metadeform.Potential: Wyvill's sextic (equation (2), docs/paper.md, correction 1) and its
degree-6 Bezier form (correction 4), the classical potentials, the plateau (correction 3)."""

import warnings

import numpy as np
import pytest

import metadeform as md


def radial(potential, plateau=0.0, R=2.0, samples=None):
    """f(r) of a potential measured through a point constraint with offset (1, 0, 0)."""
    r = np.linspace(0, 1.2 * R, 241) if samples is None else np.asarray(samples, float)
    pts = np.stack([np.zeros_like(r), r, np.zeros_like(r)], axis=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", md.FoldWarning)
        d = md.Deformer([md.Point(center=[0, 0, 0], radius=R, offset=[1, 0, 0], potential=potential, plateau=plateau)])
    return r, d.displacement(pts)[:, 0]


def test_wyvill_properties():
    R = 2.0
    _, f = radial("wyvill", R=R, samples=[0, R / 2, R, 1.5 * R])
    assert f[0] == 1.0 and f[2] == 0.0 and f[3] == 0.0
    assert f[1] == pytest.approx(0.5, abs=1e-15)
    h = 1e-6
    _, g = radial("wyvill", R=R, samples=[h, R - h])
    assert abs((g[0] - 1.0) / h) < 1e-5  # f'(0) = 0
    assert abs(g[1] / h) < 1e-5  # f'(R) = 0


def test_wyvill_equals_bezier():
    g = [1, 1, 113 / 135, 23 / 45, 4 / 27, 0, 0]
    _, a = radial("wyvill")
    _, b = radial({"bezier": g})
    np.testing.assert_allclose(a, b, atol=1e-14)


@pytest.mark.parametrize("name", ["wyvill", "murakami", "nishimura", "linear", {"bezier": [1, 0.7, 0.2, 0]}])
@pytest.mark.parametrize("plateau", [0.0, 0.5])
def test_potential_ends_and_monotone(name, plateau):
    r, f = radial(name, plateau=plateau)
    assert f[0] == 1.0
    assert np.all(f[r >= 2.0] == 0.0)
    assert np.all(f[r <= plateau] == 1.0)
    assert np.all(np.diff(f) <= 1e-15)


def test_potential_formulas():
    t = np.linspace(0, 1, 11)
    _, f = radial("murakami", R=1.0, samples=t)
    np.testing.assert_allclose(f, (1 - t**2) ** 2, atol=1e-15)
    _, f = radial("nishimura", R=1.0, samples=t)
    np.testing.assert_allclose(f, np.where(t <= 1 / 3, 1 - 3 * t**2, 1.5 * (1 - t) ** 2), atol=1e-15)
    _, f = radial("linear", R=1.0, samples=t)
    np.testing.assert_allclose(f, 1 - t, atol=1e-15)


def test_plateau_rescales():
    R, RU = 2.0, 0.5
    r = np.array([0.3, 0.5, 1.0, 1.5, 1.99])
    _, f = radial("wyvill", plateau=RU, R=R, samples=r)
    np.testing.assert_allclose(f, md.Potential("wyvill")((r - RU) / (R - RU)), atol=1e-14)


def test_python_potential_matches_core():
    t = np.linspace(0, 1, 101)
    for name in ["wyvill", "murakami", "nishimura", "linear"]:
        _, f = radial(name, R=1.0, samples=t)
        np.testing.assert_allclose(f, md.Potential(name)(t), atol=1e-14)


@pytest.mark.parametrize("potential", ["wyvill", "murakami", "nishimura", "linear", {"bezier": [1, 0.7, 0.9, 0.2, 0]}])
def test_derivative_matches_finite_differences(potential):
    from metadeform.potentials import parse_potential

    p = parse_potential(potential, "potential")
    t = np.linspace(0.01, 0.99, 197)
    t = t[np.abs(t - 1 / 3) > 1e-3]  # nishimura's joint
    h = 1e-6
    np.testing.assert_allclose(p.derivative(t), (p(t + h) - p(t - h)) / (2 * h), atol=1e-7)
    assert (p.derivative([0.0, 1.0, 1.5]) == 0).all()


def test_profile_applies_the_plateau():
    from metadeform.potentials import parse_potential

    p = parse_potential("wyvill", "potential")
    r = np.array([0.0, 0.3, 0.65, 1.0, 2.0])
    f, dfdr = p.profile(r, 1.0, 0.3, derivative=True)
    np.testing.assert_allclose(f, [1, 1, 0.5, 0, 0], atol=1e-15)
    np.testing.assert_allclose(dfdr, p.derivative((r - 0.3) / 0.7) / 0.7)


def test_constructor_checks_like_the_spec():
    # A potential built in Python is checked as a spec's is; its control values become a tuple
    # (a list is accepted, and the potential stays hashable for the fold warning's cache).
    p = md.Potential("bezier", [1, 1, 0.3, 0])
    assert p.control_values == (1.0, 1.0, 0.3, 0.0) and hash(p) == hash(md.Potential("bezier", (1, 1, 0.3, 0)))
    assert p.max_slope() > 0
    with pytest.raises(md.SpecError, match=r"^potential: unknown potential 'bogus'; expected one of wyvill"):
        md.Potential("bogus")
    with pytest.raises(md.SpecError, match=r"^potential\.control_values: expected a list of control values, got"):
        md.Potential("bezier")
    with pytest.raises(md.SpecError, match=r"^potential\.control_values\[1\]: the last control value must be 0"):
        md.Potential("bezier", [1, 0.5])
    with pytest.raises(md.SpecError, match=r"^potential\.control_values: only for 'bezier', not 'wyvill'"):
        md.Potential("wyvill", [1, 0])
