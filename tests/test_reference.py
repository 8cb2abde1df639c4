"""The numpy reference model (tests/reference.py) and the package's agreement with it.

* ``test_ref_*``: self-tests of the reference against the properties the paper states and
  against independent brute-force / closed-form computations. They do not need the package.
* ``test_agree_*``: ``metadeform.Deformer.from_spec(spec)`` against the reference, for every
  constraint kind x potential x metric (where allowed) x plateau, to ``atol=1e-10``.
"""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest
import reference as ref  # tests/reference.py, on sys.path through conftest.py

WYVILL_G = [1.0, 1.0, 113.0 / 135.0, 23.0 / 45.0, 4.0 / 27.0, 0.0, 0.0]

KINDS = ["point", "aniso_point", "segment", "polyline", "bezier", "polygon", "triangle", "sphere", "box", "capsule"]
METRIC_KINDS = {"point", "aniso_point", "segment", "polyline"}
POTENTIALS = [
    "wyvill",
    "murakami",
    "nishimura",
    "linear",
    {"bezier": [1.0, 0.9, 0.4, 0.0]},
    {"bezier": [1.0, 1.3, -0.2, 0.5, 0.1, 0.0]},
]
METRICS = ["euclidean", "manhattan", "chebyshev", {"p": 1.5}, {"p": 3.0}, {"blend": 0.35}]
ATOL = 1e-10

# Large random offsets make the package warn that space may fold; irrelevant to these value checks.
pytestmark = pytest.mark.filterwarnings("ignore:.*can fold space")


def _id(v):
    if isinstance(v, dict):
        ((k, x),) = v.items()
        return f"{k}{len(x)}" if isinstance(x, list) else f"{k}{x}"
    return str(v)


# ============================================================================================
# random constraints and points
# ============================================================================================


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))[None, :]
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _star_polygon_2d(rng, m):
    # keep angular gaps < pi so the centre stays inside (star-shaped w.r.t. the origin)
    ang = np.linspace(0, 2 * np.pi, m, endpoint=False) + rng.uniform(-0.25, 0.25, m) * (2 * np.pi / m)
    rad = rng.uniform(0.4, 1.6, m)
    return np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=1)


def metric_reach(metric):
    """Largest euclidean length of a vector of metric norm 1 (how far the influence reaches)."""
    if metric in (None, "euclidean", "manhattan"):
        return 1.0
    if metric == "chebyshev":
        return math.sqrt(3.0)
    ((key, val),) = metric.items()
    if key == "p":
        return 3.0 ** max(0.5 - 1.0 / val, 0.0)
    return 1.0 / ((1.0 - val) + val / math.sqrt(3.0))


def make_constraint(kind, rng, potential="wyvill", plateau_frac=0.0, metric=None):
    """A random constraint dict of the given kind plus a sampler of points on the constraint."""
    R = float(rng.uniform(0.6, 1.8))
    c = {"offset": rng.normal(size=3).tolist(), "potential": potential}
    center = rng.uniform(-1, 1, 3)
    if kind == "aniso_point":
        radii = rng.uniform(0.4, 1.8, 3)
        rot = random_rotation(rng)
        c.update(kind="point", center=center.tolist(), radii=radii.tolist(), rotation=rot.tolist())
        if plateau_frac:
            c["plateau"] = plateau_frac
        if metric is not None:
            c["metric"] = metric

        def on(k):
            # points spread inside the (rotated) ellipsoid-like influence region, plus the centre
            pts = center + (rng.uniform(-0.8, 0.8, (k, 3)) * radii) @ rot.T
            pts[: max(1, k // 8)] = center
            return pts

        return c, on, 0.4 * float(radii.max()) * metric_reach(metric)
    c["radius"] = R
    if plateau_frac:
        c["plateau"] = plateau_frac * R
    if metric is not None:
        c["metric"] = metric
    extent = R
    if kind == "point":
        c.update(kind="point", center=center.tolist())

        def on(k):
            return np.repeat(center[None], k, axis=0)

        extent = R * metric_reach(metric)
    elif kind in ("segment", "capsule"):
        A = center
        B = center + rng.normal(size=3) * 1.2
        c.update(kind=kind, start=A.tolist(), end=B.tolist())
        rc = 0.0
        if kind == "capsule":
            rc = float(rng.uniform(0.1, 0.6))
            c["capsule_radius"] = rc

        def on(k):
            s = rng.uniform(0, 1, (k, 1))
            d = rng.normal(size=(k, 3))
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            return A + s * (B - A) + d * rc * rng.uniform(0, 1, (k, 1))

        extent = R * metric_reach(metric) + rc
    elif kind == "polyline":
        m = int(rng.integers(2, 6))
        pts = center + np.cumsum(rng.normal(size=(m, 3)) * 0.8, axis=0)
        c.update(kind="polyline", points=pts.tolist())

        def on(k):
            i = rng.integers(0, m - 1, k)
            s = rng.uniform(0, 1, (k, 1))
            return pts[i] + s * (pts[i + 1] - pts[i])

        extent = R * metric_reach(metric)
    elif kind == "bezier":
        n = 3
        ctrl = center + rng.normal(size=(n + 1, 3)) * 0.9
        c.update(kind="bezier", control_points=ctrl.tolist())

        def on(k):
            return ref.bezier_eval(ctrl, rng.uniform(0, 1, k))
    elif kind in ("polygon", "triangle"):
        if kind == "triangle":
            v2 = _star_polygon_2d(rng, 3)
        else:
            v2 = _star_polygon_2d(rng, int(rng.integers(4, 9)))
        rot = random_rotation(rng)
        V = center + np.column_stack([v2, np.zeros(len(v2))]) @ rot.T
        c.update(kind=kind, vertices=V.tolist())
        mv = len(V)

        def on(k):
            i = rng.integers(0, mv, k)
            s = rng.uniform(0, 1, (k, 1))
            w = rng.uniform(0, 1, (k, 1))
            edge_pt = V[i] + s * (V[(i + 1) % mv] - V[i])
            # for the triangle, V.mean is inside; the star polygon is star-shaped w.r.t. `center`
            base = center if kind == "polygon" else V.mean(axis=0)
            return base + w * (edge_pt - base)
    elif kind == "sphere":
        rs = float(rng.uniform(0.2, 0.9))
        c.update(kind="sphere", center=center.tolist(), sphere_radius=rs)

        def on(k):
            d = rng.normal(size=(k, 3))
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            return center + d * rs * rng.uniform(0, 1, (k, 1))

        extent = R + rs
    elif kind == "box":
        half = rng.uniform(0.1, 0.9, 3)
        rot = random_rotation(rng)
        c.update(kind="box", center=center.tolist(), half_extents=half.tolist(), rotation=rot.tolist())

        def on(k):
            return center + (rng.uniform(-1, 1, (k, 3)) * half) @ rot.T

        extent = R
    else:
        raise ValueError(kind)
    return c, on, extent


def make_points(rng, on, extent, n=300):
    """Points mostly inside the influence region; some exactly / nearly on the constraint."""
    n_on = n // 10
    n_near = n // 10
    n_in = n - n_on - n_near
    d = rng.normal(size=(n_in, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    far = on(n_in) + d * extent * rng.uniform(0, 1.25, (n_in, 1))
    near = on(n_near) + rng.normal(size=(n_near, 3)) * 1e-7
    return np.concatenate([on(n_on), near, far])


# ============================================================================================
# self-tests of the reference
# ============================================================================================


def _dpot(name, t, h=1e-7):
    return (ref.potential(name, t + h) - ref.potential(name, t - h)) / (2 * h)


def test_ref_wyvill_properties():
    R = 1.7
    f = lambda r: ref.falloff(np.array([r]), R, "wyvill")[0]  # noqa: E731
    assert f(0.0) == pytest.approx(1.0, abs=1e-15)
    assert f(R) == pytest.approx(0.0, abs=1e-15)
    assert f(R / 2) == pytest.approx(0.5, abs=1e-15)
    assert f(2 * R) == 0.0
    h = 1e-6
    assert (f(h) - f(0.0)) / h == pytest.approx(0.0, abs=1e-5)  # f'(0) = 0 (one-sided)
    assert (f(R) - f(R - h)) / h == pytest.approx(0.0, abs=1e-5)  # f'(R) = 0
    t = np.linspace(0, 1, 1001)
    assert np.all(np.diff(ref.potential("wyvill", t)) <= 1e-15)  # decreasing


def test_ref_wyvill_is_bezier_degree6():
    t = np.linspace(0, 1.2, 2001)
    np.testing.assert_allclose(ref.potential({"bezier": WYVILL_G}, t), ref.potential("wyvill", t), atol=1e-14)


@pytest.mark.parametrize("name", ["murakami", "nishimura", "linear", "wyvill"])
def test_ref_potential_ends_and_continuity(name):
    assert ref.potential(name, np.array([0.0]))[0] == pytest.approx(1.0, abs=1e-15)
    assert ref.potential(name, np.array([1.0]))[0] == pytest.approx(0.0, abs=1e-15)
    assert ref.potential(name, np.array([1.5]))[0] == 0.0
    t = np.linspace(0, 1, 100001)
    v = ref.potential(name, t)
    assert np.max(np.abs(np.diff(v))) < 1e-4  # continuous
    if name != "linear":
        assert abs(_dpot(name, np.array([1e-6]))[0]) < 1e-4  # f'(0) = 0
        assert abs(_dpot(name, np.array([1 - 1e-6]))[0]) < 1e-4  # f'(1) = 0
        dv = np.diff(v) / np.diff(t)
        assert np.max(np.abs(np.diff(dv))) < 1e-3  # C1 (nishimura at 1/3)


def test_ref_nishimura_pieces():
    third = 1.0 / 3.0
    assert ref.potential("nishimura", np.array([third]))[0] == pytest.approx(2.0 / 3.0, abs=1e-15)
    left = 1 - 3 * (third - 1e-9) ** 2
    right = 1.5 * (1 - third - 1e-9) ** 2
    assert left == pytest.approx(right, abs=1e-8)
    np.testing.assert_allclose(ref.potential("murakami", np.array([0.5])), [(1 - 0.25) ** 2])


def test_ref_plateau():
    R, RU = 2.0, 0.5
    r = np.linspace(0, 3, 3001)
    f = ref.falloff(r, R, "wyvill", RU)
    assert np.all(f[r <= RU] == 1.0)
    assert np.all(f[r >= R] == 0.0)
    np.testing.assert_allclose(ref.falloff(np.array([RU + (R - RU) / 2]), R, "wyvill", RU), [0.5], atol=1e-15)
    assert np.max(np.abs(np.diff(f))) < 1e-2


@pytest.mark.seed(3)
def test_ref_metric_norms(rng):
    v = rng.normal(size=(50, 3))
    np.testing.assert_allclose(ref.norm(v, {"p": 1}), np.abs(v).sum(1))
    np.testing.assert_allclose(ref.norm(v, {"p": 2}), np.linalg.norm(v, axis=1))
    np.testing.assert_allclose(ref.norm(v, {"p": 3.0}), (np.abs(v) ** 3).sum(1) ** (1 / 3))
    np.testing.assert_allclose(ref.norm(v, {"p": 400.0}), np.abs(v).max(1), rtol=1e-2)
    np.testing.assert_allclose(ref.norm(v, {"blend": 0.0}), np.linalg.norm(v, axis=1))
    np.testing.assert_allclose(ref.norm(v, {"blend": 1.0}), np.abs(v).max(1))
    np.testing.assert_allclose(ref.norm(v, "chebyshev"), np.abs(v).max(1))


@pytest.mark.parametrize("metric", ["euclidean", "manhattan", "chebyshev"])
@pytest.mark.seed(11)
def test_ref_segment_golden_section_matches_exact(metric, rng):
    """The generic convex-norm minimiser agrees with the exact L2/L1/Linf solutions."""
    for _ in range(5):
        A, B = rng.normal(size=3), rng.normal(size=3)
        P = np.concatenate([rng.normal(size=(200, 3)) * 1.5, A + rng.uniform(0, 1, (30, 1)) * (B - A)])
        exact = ref.segment_distance(P, A, B, metric)
        generic = ref._segment_distance_convex(P, A, B, metric)
        np.testing.assert_allclose(generic, exact, atol=1e-13)


@pytest.mark.parametrize("metric", METRICS)
@pytest.mark.seed(5)
def test_ref_segment_distance_vs_brute_force(metric, rng):
    A, B = rng.normal(size=3), rng.normal(size=3)
    P = rng.normal(size=(40, 3)) * 1.5
    r = ref.segment_distance(P, A, B, metric)
    ts = np.linspace(0, 1, 100001)
    brute = np.array([ref.norm(p - A - ts[:, None] * (B - A), metric).min() for p in P])
    assert np.all(r <= brute + 1e-14)  # the reference is a true minimum ...
    np.testing.assert_allclose(r, brute, atol=1e-5)  # ... and brute force approaches it


def test_ref_segment_distance_endpoints_cases():
    A, B = np.zeros(3), np.array([2.0, 0, 0])
    P = np.array([[-1.0, 1, 0], [1.0, 0.5, 0], [3.0, 0, 2], [1.0, 0, 0]])
    np.testing.assert_allclose(ref.segment_distance(P, A, B), [math.sqrt(2), 0.5, math.sqrt(5), 0])
    np.testing.assert_allclose(ref.segment_distance(P, A, B, "manhattan"), [2, 0.5, 3, 0])
    np.testing.assert_allclose(ref.segment_distance(P, A, B, "chebyshev"), [1, 0.5, 2, 0])


@pytest.mark.parametrize("degree", [1, 2, 3, 4, 6, 7])
def test_ref_bezier_curve_distance(degree):
    rng = np.random.default_rng(degree)
    ctrl = rng.normal(size=(degree + 1, 3))
    P = np.concatenate([rng.normal(size=(60, 3)) * 1.5, ref.bezier_eval(ctrl, rng.uniform(0, 1, 10))])
    r = ref.bezier_curve_distance(P, ctrl)
    us = np.linspace(0, 1, 200001)
    pts = ref.bezier_eval(ctrl, us)
    brute = np.array([np.sqrt(((p - pts) ** 2).sum(1)).min() for p in P])
    assert np.all(r <= brute + 1e-14)
    np.testing.assert_allclose(r[:-10], brute[:-10], atol=1e-8)  # brute force off the curve
    np.testing.assert_allclose(r[-10:], 0.0, atol=1e-12)


@pytest.mark.seed(8)
def test_ref_bezier_degree_elevated_segment(rng):
    A, B = rng.normal(size=3), rng.normal(size=3)
    P = rng.normal(size=(200, 3))
    seg = ref.segment_distance(P, A, B)
    for n in (1, 2, 3, 5):
        ctrl = A + np.linspace(0, 1, n + 1)[:, None] * (B - A)
        np.testing.assert_allclose(ref.bezier_curve_distance(P, ctrl), seg, atol=1e-13)


def _closest_on_triangle(P, a, b, c):
    """Ericson, Real-Time Collision Detection 5.1.5 (vectorized), independent of the reference."""
    ab, ac = b - a, c - a
    ap = P - a
    d1, d2 = ap @ ab, ap @ ac
    bp = P - b
    d3, d4 = bp @ ab, bp @ ac
    cp = P - c
    d5, d6 = cp @ ab, cp @ ac
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    v = vb / denom
    w = vc / denom
    res = a + v[:, None] * ab + w[:, None] * ac
    # edge regions
    with np.errstate(divide="ignore", invalid="ignore"):
        cond_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        wbc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        res = np.where(cond_bc[:, None], b + wbc[:, None] * (c - b), res)
        cond_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        wac = d2 / (d2 - d6)
        res = np.where(cond_ac[:, None], a + wac[:, None] * ac, res)
        cond_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        vab = d1 / (d1 - d3)
        res = np.where(cond_ab[:, None], a + vab[:, None] * ab, res)
    res = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, res)
    res = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, res)
    res = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, res)
    return np.linalg.norm(P - res, axis=1)


@pytest.mark.parametrize("seed", range(4))
def test_ref_polygon_vs_triangle_fan(seed):
    """A star-shaped (possibly non-convex) polygon is the union of its fan triangles."""
    rng = np.random.default_rng(seed)
    m = 3 + seed * 2
    v2 = _star_polygon_2d(rng, m)
    rot = random_rotation(rng)
    center = rng.normal(size=3)
    V = center + np.column_stack([v2, np.zeros(m)]) @ rot.T
    P = np.concatenate(
        [
            center + rng.normal(size=(300, 3)) * 1.2,
            center + np.column_stack([rng.uniform(-1.6, 1.6, (100, 2)), np.zeros(100)]) @ rot.T,
        ]
    )
    fan = np.min([_closest_on_triangle(P, center, V[i], V[(i + 1) % m]) for i in range(m)], axis=0)
    np.testing.assert_allclose(ref.polygon_distance(P, V), fan, atol=1e-12)
    if m == 3:
        np.testing.assert_allclose(ref.polygon_distance(P, V), _closest_on_triangle(P, *V), atol=1e-12)


@pytest.mark.seed(2)
def test_ref_volumes(rng):
    rot = random_rotation(rng)
    C = np.array([0.5, -0.2, 1.0])
    half = np.array([0.3, 0.6, 0.9])
    inside = C + (rng.uniform(-1, 1, (50, 3)) * half) @ rot.T
    assert np.all(ref.box_distance(inside, C, half, rot) == 0.0)
    for k in range(3):
        p = C + rot[:, k] * (half[k] + 0.25)
        assert ref.box_distance(p[None], C, half, rot)[0] == pytest.approx(0.25, abs=1e-14)
    corner = C + rot @ (half + np.array([0.1, 0.2, 0.2]))
    assert ref.box_distance(corner[None], C, half, rot)[0] == pytest.approx(0.3, abs=1e-14)
    assert ref.sphere_distance(np.array([[0, 0, 3.0], [0, 0, 0.5]]), np.zeros(3), 1.0).tolist() == [2.0, 0.0]
    A, B = np.zeros(3), np.array([0, 0, 2.0])
    np.testing.assert_allclose(
        ref.capsule_distance(np.array([[1.5, 0, 1], [0, 0, 3], [0.1, 0, 1]]), A, B, 0.5), [1.0, 0.5, 0.0], atol=1e-15
    )


@pytest.mark.seed(4)
def test_ref_aniso_point_axes(rng):
    rot = random_rotation(rng)
    radii = np.array([0.5, 1.0, 2.0])
    c = {"kind": "point", "center": [0, 0, 0], "radii": radii.tolist(), "rotation": rot.tolist(), "offset": [1, 0, 0]}
    for k in range(3):
        p = rot[:, k] * radii[k] / 2
        assert ref.constraint_field(c, p[None])[0] == pytest.approx(0.5, abs=1e-14)
        assert ref.constraint_field(c, (rot[:, k] * radii[k])[None])[0] == pytest.approx(0.0, abs=1e-14)
    c["plateau"] = 0.5
    assert ref.constraint_field(c, (rot[:, 2] * 0.99)[None])[0] == 1.0  # t = 0.495 < 0.5
    assert ref.constraint_field(c, (rot[:, 2] * 1.5)[None])[0] == pytest.approx(0.5, abs=1e-14)


def test_ref_jacobian_point_closed_form(rng):
    C = np.array([0.2, 0.1, -0.3])
    R = 1.3
    off = np.array([0.5, -1.0, 2.0])
    spec = {"constraints": [{"kind": "point", "center": C.tolist(), "radius": R, "offset": off.tolist()}]}
    P = C + rng.normal(size=(100, 3)) * 0.6
    d = P - C
    t2 = (d * d).sum(1) / R**2
    dfdt2 = -22 / 9 + 2 * 17 / 9 * t2 - 3 * 4 / 9 * t2**2
    grad = np.where((t2 < 1)[:, None], dfdt2[:, None] * 2 * d / R**2, 0.0)
    J = np.eye(3)[None] + off[None, :, None] * grad[:, None, :]
    np.testing.assert_allclose(ref.reference_jacobian(spec, P), J, atol=1e-8)


@pytest.mark.seed(9)
def test_ref_multi_constraint_sum(rng):
    cs = [make_constraint(k, rng)[0] for k in ("point", "segment", "sphere")]
    P = rng.normal(size=(50, 3))
    total = ref.reference_displacement({"constraints": cs}, P)
    parts = sum(ref.reference_displacement({"constraints": [c]}, P) for c in cs)
    np.testing.assert_allclose(total, parts, atol=1e-15)


# ============================================================================================
# agreement of the package with the reference
# ============================================================================================


@pytest.fixture(scope="module")
def md():
    # imported here, not at the top: the self-tests above run without the package; an agreement
    # test whose package does not import fails (an error in this fixture), never skips
    import metadeform

    return metadeform


def _seed(*parts):
    """A stable seed from the parameters (hash() of str is salted per process)."""
    return zlib.crc32("|".join(_id(p) for p in parts).encode())


def _cases():
    for kind in KINDS:
        metrics = METRICS if kind in METRIC_KINDS else [None]
        for pot in POTENTIALS:
            for metric in metrics:
                for plateau in (0.0, 0.3):
                    yield pytest.param(
                        kind, pot, metric, plateau, id=f"{kind}-{_id(pot)}-{_id(metric)}-plateau{plateau}"
                    )


def _check(md, spec, P, atol=ATOL):
    got = md.Deformer.from_spec(spec).displacement(P)
    want = ref.reference_displacement(spec, P)
    assert got.shape == want.shape
    err = np.abs(np.asarray(got, dtype=np.float64) - want)
    if err.max() > atol:
        i = int(np.argmax(err.max(axis=1)))
        pytest.fail(
            f"max |package - reference| = {err.max():.3e} > {atol:g} at point {P[i].tolist()} "
            f"(package {np.asarray(got)[i].tolist()}, reference {want[i].tolist()}); "
            f"{int((err.max(axis=1) > atol).sum())}/{len(P)} points off; spec {spec}"
        )


@pytest.mark.slow  # 360 cases
@pytest.mark.parametrize("kind,pot,metric,plateau", list(_cases()))
def test_agree_single(md, kind, pot, metric, plateau):
    rng = np.random.default_rng(_seed(kind, pot, metric, plateau))
    for _ in range(2):
        c, on, extent = make_constraint(kind, rng, pot, plateau, metric)
        P = make_points(rng, on, extent, 300)
        _check(md, {"constraints": [c]}, P)


@pytest.mark.parametrize("degree", [1, 2, 4, 5, 7])
@pytest.mark.parametrize("plateau", [0.0, 0.4])
def test_agree_bezier_degrees(md, degree, plateau):
    rng = np.random.default_rng(100 + degree)
    R = 0.9
    ctrl = rng.normal(size=(degree + 1, 3))
    c = {"kind": "bezier", "control_points": ctrl.tolist(), "radius": R, "offset": [0.3, -1, 0.7]}
    if plateau:
        c["plateau"] = plateau * R
    d = rng.normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    P = ref.bezier_eval(ctrl, rng.uniform(0, 1, 300)) + d * rng.uniform(0, 1.3 * R, (300, 1))
    P[:20] = ref.bezier_eval(ctrl, np.linspace(0, 1, 20))
    _check(md, {"constraints": [c]}, P)


@pytest.mark.parametrize("seed", range(3))
def test_agree_multi_constraint(md, seed):
    rng = np.random.default_rng(1000 + seed)
    cs, samplers = [], []
    for kind in KINDS:
        pot = POTENTIALS[int(rng.integers(len(POTENTIALS)))]
        metric = METRICS[int(rng.integers(len(METRICS)))] if kind in METRIC_KINDS else None
        c, on, extent = make_constraint(kind, rng, pot, float(rng.choice([0.0, 0.25])), metric)
        cs.append(c)
        samplers.append((on, extent))
    P = np.concatenate([make_points(rng, on, ext, 40) for on, ext in samplers])
    _check(md, {"constraints": cs}, P)


@pytest.mark.parametrize("kind", KINDS)
def test_agree_float32(md, kind):
    rng = np.random.default_rng(77 + KINDS.index(kind))
    metric = {"blend": 0.4} if kind in METRIC_KINDS else None
    c, on, extent = make_constraint(kind, rng, "wyvill", 0.2, metric)
    spec = {"constraints": [c]}
    P32 = make_points(rng, on, extent, 300).astype(np.float32)
    want = ref.reference_displacement(spec, P32.astype(np.float64))
    d = md.Deformer.from_spec(spec)
    scale = float(np.max(np.abs(c["offset"])))
    got = d.displacement(P32)
    np.testing.assert_allclose(np.asarray(got, dtype=np.float64), want, rtol=1e-5, atol=2e-5 * scale)
    moved = d(P32)
    assert moved.dtype == np.float32
    np.testing.assert_allclose(
        moved.astype(np.float64), P32.astype(np.float64) + want, rtol=1e-5, atol=2e-5 * max(scale, 1.0)
    )


@pytest.mark.parametrize("metric", [None, "chebyshev", {"p": 3.0}])
@pytest.mark.parametrize("plateau", [0.0, 0.35])
@pytest.mark.seed(31)
def test_agree_aniso_point_rotation(md, metric, plateau, rng):
    rot = random_rotation(rng)
    radii = np.array([0.3, 0.9, 2.2])
    C = np.array([0.1, -0.4, 0.25])
    c = {
        "kind": "point",
        "center": C.tolist(),
        "radii": radii.tolist(),
        "rotation": rot.tolist(),
        "offset": [1.0, 2.0, -0.5],
        "potential": "wyvill",
    }
    if metric is not None:
        c["metric"] = metric
    if plateau:
        c["plateau"] = plateau
    # points along the rotated axes at known fractions, plus random ones
    fr = np.linspace(0, 1.2, 25)
    axes = np.concatenate([C + fr[:, None] * (rot[:, k] * radii[k])[None] for k in range(3)])
    P = np.concatenate([axes, C + (rng.uniform(-1.2, 1.2, (300, 3)) * radii) @ rot.T])
    _check(md, {"constraints": [c]}, P)
    # sanity of the expectation itself: half way along each axis -> f = 1/2 when no plateau
    if plateau == 0.0 and metric is None:
        half = np.stack([C + rot[:, k] * radii[k] / 2 for k in range(3)])
        got = md.Deformer.from_spec({"constraints": [c]}).displacement(half)
        np.testing.assert_allclose(got, 0.5 * np.array([c["offset"]] * 3), atol=1e-12)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("pot", ["wyvill", "murakami", "nishimura"])
@pytest.mark.parametrize("plateau", [0.0, 0.3])
def test_agree_jacobian(md, kind, pot, plateau):
    """Jacobian vs central differences of the reference (smooth potentials, euclidean)."""
    rng = np.random.default_rng(_seed("jac", kind, pot, plateau))
    c, on, extent = make_constraint(kind, rng, pot, plateau, None)
    spec = {"constraints": [c]}
    P = make_points(rng, on, extent, 120)
    got = md.Deformer.from_spec(spec).jacobian(P)
    assert got.shape == (len(P), 3, 3)
    assert got.dtype == np.float64
    want = ref.reference_jacobian(spec, P)
    np.testing.assert_allclose(got, want, atol=2e-5)


def _special_specs():
    """Hand-made degenerate / axis-aligned geometry where breakpoints or tests coincide."""
    L = [[0, 0, 0], [2, 0, 0], [2, 1, 0], [1, 1, 0], [1, 2, 0], [0, 2, 0]]  # L-shape, xy-plane
    yield "segment-axis-aligned", [{"kind": "segment", "start": [0, 0, 0], "end": [1.5, 0, 0]}]
    yield "segment-diagonal", [{"kind": "segment", "start": [0, 0, 0], "end": [1, 1, 1]}]
    yield "segment-2d-diagonal", [{"kind": "segment", "start": [0, 0, 0], "end": [1, -1, 0]}]
    yield "polyline-zigzag", [{"kind": "polyline", "points": [[0, 0, 0], [1, 1, 0], [2, 0, 0], [3, 1, 1]]}]
    yield "polygon-L-xy", [{"kind": "polygon", "vertices": L}]
    yield "polygon-L-yz", [{"kind": "polygon", "vertices": [[0, p[0], p[1]] for p in L]}]
    yield "polygon-L-xz-reversed", [{"kind": "polygon", "vertices": [[p[0], 0, p[1]] for p in L[::-1]]}]
    yield "polygon-square", [{"kind": "polygon", "vertices": [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]}]
    yield (
        "polygon-collinear-vertex",
        [{"kind": "polygon", "vertices": [[0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 2, 0], [1, 1, 0], [0, 2, 0]]}],
    )
    yield "triangle-xy", [{"kind": "triangle", "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]]}]
    yield "box-no-rotation", [{"kind": "box", "center": [0, 0, 0], "half_extents": [0.5, 0.2, 0.8]}]
    yield "aniso-no-rotation", [{"kind": "point", "center": [0, 0, 0], "radii": [0.5, 1, 1.5]}]
    yield "bezier-cusp", [{"kind": "bezier", "control_points": [[0, 0, 0], [1, 1, 0], [0, 1, 0], [1, 0, 0]]}]
    yield "bezier-loop", [{"kind": "bezier", "control_points": [[0, 0, 0], [2, 1, 0], [-1, 1, 0], [1, 0, 0]]}]
    yield "bezier-closed", [{"kind": "bezier", "control_points": [[0, 0, 0], [1, 1, 0], [-1, 1, 0], [0, 0, 0]]}]
    yield "bezier-elevated-line", [{"kind": "bezier", "control_points": [[0, 0, 0], [0.5, 0, 0], [1, 0, 0]]}]
    rng = np.random.default_rng(4242)
    yield "bezier-degree12", [{"kind": "bezier", "control_points": (rng.normal(size=(13, 3)) * 0.8).tolist()}]
    yield "capsule-axis", [{"kind": "capsule", "start": [0, 0, 0], "end": [0, 0, 1], "capsule_radius": 0.3}]


_SPECIALS = list(_special_specs())


def _special_cases():
    for name, cons in _SPECIALS:
        metric_ok = cons[0]["kind"] in ("point", "segment", "polyline")
        for metric in [None, "manhattan", "chebyshev", {"blend": 0.5}] if metric_ok else [None]:
            yield pytest.param(name, cons, metric, id=f"{name}-{_id(metric)}")


@pytest.mark.parametrize("name,cons,metric", list(_special_cases()))
@pytest.mark.slow
def test_agree_special_geometry(md, name, cons, metric):
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    c = dict(cons[0], radius=0.8, offset=[0.4, -0.3, 0.2], potential="wyvill", plateau=0.1)
    if "radii" in c:
        del c["radius"]
        c["plateau"] = 0.1
    if metric is not None:
        c["metric"] = metric
    spec = {"constraints": [c]}
    # a grid of points (hits exact ties, in-plane points, axis-aligned breakpoints) plus jitter
    g = np.linspace(-1.0, 3.0, 17)
    grid = np.stack(np.meshgrid(g, g, np.linspace(-1, 2, 13), indexing="ij"), axis=-1).reshape(-1, 3)
    P = np.concatenate([grid, grid[rng.choice(len(grid), 300)] + rng.normal(size=(300, 3)) * 0.05])
    if name == "bezier-degree12":
        P = P[::4]  # the reference is slow for high degrees
    _check(md, spec, P)
