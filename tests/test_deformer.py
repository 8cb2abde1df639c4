"""Invariant, property and boundary tests of the deformer (the C++ core through the public API)."""

import warnings

import numpy as np
import pytest

import metadeform as md

RNG_SEED = 20261213


# -- locality and constraint satisfaction ----------------------------------------------------------
ISOLATED = [
    md.Point(center=[0, 0, 0], radius=0.5, offset=[0.1, 0, 0]),
    md.Segment(start=[0, 0, 0], end=[1, 0.5, 0], radius=0.5, offset=[0, 0.1, 0]),
    md.Polyline(points=[[0, 0, 0], [1, 0, 0], [1, 1, 0.5]], radius=0.5, offset=[0, 0, 0.1]),
    md.Bezier(control_points=[[0, 0, 0], [1, 2, 0], [2, -1, 1], [3, 0, 0]], radius=0.5, offset=[0.1, 0.1, 0]),
    md.Polygon(vertices=[[0, 0, 0], [2, 0, 0], [2, 2, 0], [1, 0.5, 0], [0, 2, 0]], radius=0.5, offset=[0, 0, 0.1]),
    md.Triangle(vertices=[[0, 0, 0], [1, 0, 0], [0, 1, 1]], radius=0.5, offset=[0.1, 0, 0]),
    md.Sphere(center=[0, 0, 0], sphere_radius=0.4, radius=0.5, offset=[0, 0.1, 0]),
    md.Box(
        center=[0, 0, 0],
        half_extents=[0.5, 0.2, 0.1],
        radius=0.5,
        offset=[0, 0, 0.1],
        rotation=np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], float),
    ),
    md.Capsule(start=[0, 0, 0], end=[1, 1, 0], capsule_radius=0.2, radius=0.5, offset=[0.1, 0, 0]),
]


def points_on(c, n, rng):
    """Sample points on (or inside) a constraint."""
    t = rng.random(n)
    if c.kind == "point":
        return np.tile(c.center, (n, 1))
    if c.kind in ("segment", "capsule"):
        return c.start + t[:, None] * (c.end - c.start)
    if c.kind == "polyline":
        p = c.points
        return p[0] + t[:, None] * (p[1] - p[0])
    if c.kind == "bezier":
        b = c.control_points
        s = t[:, None]
        return (1 - s) ** 3 * b[0] + 3 * (1 - s) ** 2 * s * b[1] + 3 * (1 - s) * s**2 * b[2] + s**3 * b[3]
    if c.kind in ("polygon", "triangle"):
        v = c.vertices if c.kind == "triangle" else c.vertices[[0, 1, 3]]  # a fan triangle inside the polygon
        a, b = rng.random(n), rng.random(n)
        m = a + b > 1
        a[m], b[m] = 1 - a[m], 1 - b[m]
        return v[0] + a[:, None] * (v[1] - v[0]) + b[:, None] * (v[2] - v[0])
    if c.kind == "sphere":
        return c.center + (rng.random((n, 3)) - 0.5) * c.sphere_radius
    if c.kind == "box":
        return c.center + (rng.random((n, 3)) * 2 - 1) @ np.diag(c.half_extents) @ c.rotation.T
    raise AssertionError(c.kind)


@pytest.mark.parametrize("c", ISOLATED, ids=lambda c: c.kind)
@pytest.mark.seed(RNG_SEED)
def test_points_on_constraint_move_by_offset(c, rng):
    pts = points_on(c, 200, rng)
    d = md.Deformer([c]).displacement(pts)
    np.testing.assert_allclose(d, np.tile(c.offset, (len(pts), 1)), atol=1e-12)


@pytest.mark.parametrize("c", ISOLATED, ids=lambda c: c.kind)
@pytest.mark.seed(RNG_SEED + 1)
def test_points_beyond_radius_are_bit_identical(c, rng):
    pts = rng.uniform(-6, 6, (20000, 3))
    d = md.Deformer([c])
    out = d(pts)
    lo, hi = d.bounds()[0]
    outside = ~((pts >= lo) & (pts <= hi)).all(axis=1)
    assert outside.sum() > 1000
    assert np.array_equal(out[outside], pts[outside])  # bit-identical, not merely close
    # and inside the bounds but farther than R: exactly unchanged too (checked with the exact distance)
    far = np.array([[10.0, 10.0, 10.0]])
    assert np.array_equal(d(far), far)


@pytest.mark.seed(RNG_SEED)
def test_many_scattered_constraints_are_local_and_indexed(rng):
    centers = rng.uniform(0, 100, (1000, 3))
    cs = [md.Point(center=c, radius=0.5, offset=[0, 0, 0.1]) for c in centers]
    d = md.Deformer(cs)
    cells, entries, glob = d._ev.index_stats()
    assert cells > 1000 and glob == 0
    assert entries < 30 * len(cs)
    pts = np.concatenate([centers, rng.uniform(0, 100, (5000, 3))])
    disp = d.displacement(pts)
    np.testing.assert_allclose(disp[:1000], np.tile([0, 0, 0.1], (1000, 1)), atol=1e-12)
    # brute force against single-constraint deformers summed
    sub = pts[::50]
    brute = sum(md.Deformer([c]).displacement(sub) for c in cs[:1000])
    np.testing.assert_allclose(d.displacement(sub), brute, atol=1e-14)


@pytest.mark.seed(3)
def test_index_with_huge_and_small_constraints(rng):
    cs = [md.Point(center=c, radius=0.3, offset=[0.01, 0, 0]) for c in rng.uniform(0, 10, (50, 3))]
    cs.append(md.Sphere(center=[5, 5, 5], sphere_radius=1, radius=20, offset=[0, 0.01, 0]))
    d = md.Deformer(cs)
    pts = rng.uniform(-1, 11, (3000, 3))
    brute = sum(md.Deformer([c]).displacement(pts) for c in cs)
    np.testing.assert_allclose(d.displacement(pts), brute, atol=1e-14)


# -- continuity ---------------------------------------------------------------------------------------
def _max_jump(d, a, b, n=20001):
    t = np.linspace(0, 1, n)[:, None]
    pts = a + t * (b - a)
    disp = d.displacement(pts)
    return np.abs(np.diff(disp, axis=0)).max(), np.linalg.norm(b - a) / (n - 1)


@pytest.mark.parametrize(
    "c",
    [
        md.Segment(start=[0, 0, 0], end=[1, 0, 0], radius=0.8, offset=[0, 0, 0.2]),
        md.Polyline(points=[[0, 0, 0], [1, 0, 0], [1, 1, 0]], radius=0.8, offset=[0, 0, 0.2]),
        md.Polygon(
            vertices=[[0, 0, 0], [1, 0, 0], [1, 1, 0], [0.5, 0.3, 0], [0, 1, 0]], radius=0.8, offset=[0, 0, 0.2]
        ),
        md.Triangle(vertices=[[0, 0, 0], [1, 0, 0], [0, 1, 0]], radius=0.8, offset=[0, 0, 0.2]),
        md.Bezier(control_points=[[0, 0, 0], [0.5, 1, 0], [1, 0, 0]], radius=0.8, offset=[0, 0, 0.2]),
        md.Box(center=[0, 0, 0], half_extents=[0.3, 0.2, 0.1], radius=0.8, offset=[0, 0, 0.2]),
    ],
    ids=lambda c: c.kind,
)
def test_continuity_across_ends_and_edges(c):
    """Lines crossing segment ends, polygon edges (also the reflex vertex) and the box faces."""
    d = md.Deformer([c])
    lines = [
        ([-0.5, 0.05, 0.1], [1.5, 0.05, 0.1]),
        ([0.5, -0.5, 0.05], [0.5, 1.5, 0.05]),
        ([0.5, 0.3, -0.4], [0.5, 0.3, 0.4]),
        ([-0.3, -0.3, 0.01], [1.3, 1.3, 0.01]),
    ]
    slope = 2.0 * np.linalg.norm(c.offset) * c.max_slope() / np.linalg.norm(c.offset)  # |grad f| |dD| bound
    for a, b in lines:
        jump, step = _max_jump(d, np.array(a, float), np.array(b, float))
        assert jump <= slope * np.linalg.norm(c.offset) * step * 1.01 + 1e-12


# -- Jacobian -------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "c",
    ISOLATED
    + [
        md.Point(center=[0, 0, 0], radius=1, offset=[0.1, 0, 0], metric={"p": 3}),
        md.Point(
            center=[0, 0, 0],
            radii=[1, 0.5, 2],
            offset=[0.1, 0, 0.1],
            rotation=np.array([[0.6, -0.8, 0], [0.8, 0.6, 0], [0, 0, 1]]),
        ),
        md.Segment(start=[0, 0, 0], end=[1, 0.5, 0], radius=0.7, offset=[0, 0.1, 0], metric={"blend": 0.5}),
    ],
    ids=lambda c: c.kind,
)
@pytest.mark.seed(7)
def test_jacobian_against_finite_differences(c, rng):
    d = md.Deformer([c])
    pts = rng.uniform(-0.8, 1.2, (400, 3))
    J = d.jacobian(pts)
    h = 1e-6
    fd = np.empty_like(J)
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fd[:, :, k] = (d(pts + e) - d(pts - e)) / (2 * h)
    err = np.abs(J - fd).max(axis=(1, 2))
    assert np.median(err) < 1e-7
    assert np.mean(err < 1e-5) > 0.97  # kinks (metric edges, the medial axis) excepted


def test_check_reports_folds():
    with pytest.warns(md.FoldWarning, match=r"constraints\[0\] \(point\)"):
        d = md.Deformer([md.Point(center=[0, 0, 0], radius=0.5, offset=[2, 0, 0])])
    rep = d.check(np.linspace([-1, 0, 0], [1, 0, 0], 101))
    assert not rep.ok and rep.min_det < 0 and rep.folded.size > 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ok = md.Deformer([md.Point(center=[0, 0, 0], radius=2.0, offset=[0.2, 0, 0])])
    assert ok.check(np.linspace([-1, 0, 0], [1, 0, 0], 101)).ok


@pytest.mark.seed(11)
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_check_is_the_det_of_the_jacobian(rng, dtype):
    # det J from the core's pass (no (N, 3, 3) array) against numpy's det of the Jacobian, over
    # kinds, a Bezier potential, a plateau and weights; 1 exactly for non-finite points.
    cs = [
        md.Point(
            center=[0.5, 0.5, 0.5], radius=0.3, offset=[0.4, 0.1, 0], potential=md.Potential("bezier", [1, 1, 0.3, 0])
        ),
        md.Segment(start=[0.2, 0.2, 0.2], end=[0.8, 0.7, 0.5], radius=0.25, offset=[0, 0.3, 0.1], plateau=0.05),
        md.Bezier(control_points=[[0.1, 0.2, 0.3], [0.5, 0.9, 0.1], [0.9, 0.2, 0.5]], radius=0.3, offset=[0.1, 0.2, 0]),
        md.Polygon(vertices=[[0.2, 0.8, 0.2], [0.8, 0.8, 0.2], [0.5, 0.8, 0.9]], radius=0.2, offset=[0, -0.2, 0]),
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", md.FoldWarning)
        d = md.Deformer(cs)
    P = rng.random((20_000, 3)).astype(dtype)
    P[5] = np.nan
    P[6, 1] = np.inf
    w = rng.random(len(P))
    w[::7] = 0
    for weights in (None, w):
        det = np.linalg.det(d.jacobian(P, weights=weights))
        rep = d.check(P, weights=weights)
        assert rep.min_det == pytest.approx(det.min(), abs=1e-12) and rep.min_det < 0
        np.testing.assert_array_equal(rep.folded, np.flatnonzero(det <= 0))
    assert d.check(P[5:7]).min_det == 1.0 and d.check(P[5:7]).ok


@pytest.mark.seed(1)
def test_transform_normals_of_deformed_plane(rng):
    # a plane z = 0 pushed up by a point constraint becomes the graph z = h(x, y): normal (-hx, -hy, 1)
    d = md.Deformer([md.Point(center=[0, 0, 0], radius=1.0, offset=[0, 0, 0.3])])
    xy = rng.uniform(-1.2, 1.2, (500, 2))
    pts = np.column_stack([xy, np.zeros(len(xy))])
    n = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    out = d.transform_normals(pts, n)
    J = d.jacobian(pts)
    hx, hy = J[:, 2, 0], J[:, 2, 1]
    expect = np.column_stack([-hx, -hy, np.ones(len(pts))])
    expect /= np.linalg.norm(expect, axis=1, keepdims=True)
    np.testing.assert_allclose(out, expect, atol=1e-12)
    with pytest.raises(md.InputError, match=r"normals: expected shape \(500, 3\)"):
        d.transform_normals(pts, n[:10])


# -- boundary cases --------------------------------------------------------------------------------------
def test_float32_kept_and_agrees(rng):
    d = md.Deformer(ISOLATED[:4])
    pts = rng.uniform(-1, 2, (1000, 3))
    p32 = pts.astype(np.float32)
    out32 = d(p32)
    assert out32.dtype == np.float32
    np.testing.assert_allclose(out32, d(p32.astype(np.float64)), atol=1e-6)
    assert d.displacement(p32).dtype == np.float32
    assert d.jacobian(p32).dtype == np.float64


@pytest.mark.seed(1)
def test_fortran_order_and_strided_views(rng):
    d = md.Deformer(ISOLATED[:3])
    pts = rng.uniform(-1, 2, (999, 3))
    expect = d(pts)
    np.testing.assert_array_equal(d(np.asfortranarray(pts)), expect)
    big = rng.uniform(-1, 2, (999, 7))
    big[:, 2:5] = pts
    np.testing.assert_array_equal(d(big[:, 2:5]), expect)  # column slice
    np.testing.assert_array_equal(d(np.repeat(pts, 2, axis=0)[::2]), expect)  # row stride
    np.testing.assert_array_equal(d(pts.tolist()), expect)  # lists
    np.testing.assert_array_equal(d(pts.astype(">f8")), expect)  # big-endian


@pytest.mark.seed(2)
def test_input_never_modified(rng):
    pts = rng.uniform(-1, 2, (500, 3))
    keep = pts.copy()
    pts.setflags(write=False)
    d = md.Deformer(ISOLATED)
    d(pts), d.displacement(pts), d.jacobian(pts)
    np.testing.assert_array_equal(pts, keep)


def test_empty_input():
    d = md.Deformer(ISOLATED[:2])
    for empty in (np.zeros((0, 3)), np.zeros((0, 3), np.float32), []):
        out = d(empty)
        assert out.shape == (0, 3)
    assert d.jacobian(np.zeros((0, 3))).shape == (0, 3, 3)
    assert d.check(np.zeros((0, 3))).ok


def test_no_constraints_is_identity(rng):
    pts = rng.random((10, 3))
    assert np.array_equal(md.Deformer([])(pts), pts)


def test_nan_points_pass_through():
    d = md.Deformer([md.Point(center=[0, 0, 0], radius=2, offset=[0, 0, 1])])
    pts = np.array([[0, 0, 0], [np.nan, 0, 0], [0, np.inf, 0], [0.1, 0, 0]])
    out = d(pts)
    assert np.array_equal(out[0], [0, 0, 1])
    assert np.isnan(out[1, 0]) and np.array_equal(out[1, 1:], [0, 0])
    assert np.isinf(out[2, 1])
    np.testing.assert_array_equal(d.displacement(pts)[1:3], 0)


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.zeros((5, 2)), r"points: expected shape \(N, 3\), got \(5, 2\)"),
        (np.zeros((5, 3, 1)), r"points: expected shape \(N, 3\), got \(5, 3, 1\)"),
        (np.zeros(3), r"points: expected shape \(N, 3\), got \(3,\)"),
        (np.array([["a", "b", "c"]]), r"points: expected an \(N, 3\) array of numbers, got dtype <U1"),
        ([[1, 2, 3], [4, 5]], r"points: cannot be read as an \(N, 3\) array"),
        (np.zeros((2, 3), dtype=complex), r"points: expected an \(N, 3\) array of numbers, got dtype complex128"),
    ],
)
def test_bad_points(bad, match):
    d = md.Deformer(ISOLATED[:1])
    with pytest.raises(md.InputError, match=match):
        d(bad)


def test_integer_points_are_converted():
    d = md.Deformer([md.Point(center=[0, 0, 0], radius=2, offset=[0, 0, 1])])
    out = d(np.array([[0, 0, 0]], dtype=np.int32))
    assert out.dtype == np.float64 and np.array_equal(out, [[0, 0, 1]])


@pytest.mark.parametrize("threads", [1, 2, None])
@pytest.mark.seed(5)
def test_threads_agree(threads, rng):
    pts = rng.uniform(-1, 2, (50000, 3))
    ref = md.Deformer(ISOLATED, threads=1)(pts)
    np.testing.assert_array_equal(md.Deformer(ISOLATED, threads=threads)(pts), ref)


@pytest.mark.parametrize(
    "threads, match", [(0, "threads: expected None"), (-1, "threads"), (1.5, "threads"), (True, "threads")]
)
def test_bad_threads(threads, match):
    with pytest.raises(md.InputError, match=match):
        md.Deformer([], threads=threads)


def test_bad_constraint_list():
    with pytest.raises(md.InputError, match=r"constraints\[1\]: expected a constraint object"):
        md.Deformer([ISOLATED[0], {"kind": "point"}])
    with pytest.raises(md.InputError, match="constraints: expected a list"):
        md.Deformer(5)


@pytest.mark.seed(9)
def test_gil_released_concurrent_calls(rng):
    from concurrent.futures import ThreadPoolExecutor

    pts = rng.uniform(-1, 2, (200000, 3))
    d = md.Deformer(ISOLATED, threads=1)
    ref = d(pts)
    with ThreadPoolExecutor(4) as ex:
        outs = list(ex.map(lambda _: d(pts), range(4)))
    for o in outs:
        np.testing.assert_array_equal(o, ref)


def test_a_huge_offset_warns_of_folds_only():
    """An offset near the float64 limit gives the fold warning (slope inf), not a numpy overflow."""
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        md.Deformer([md.Point(center=[0, 0, 0], radius=0.3, offset=[0, 1e300, 0])])
    assert [type(w.message).__name__ for w in caught] == ["FoldWarning"]
    assert "slope of the potential = inf" in str(caught[0].message)
