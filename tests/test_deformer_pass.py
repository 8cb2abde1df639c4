"""The deformer's one pass: weights, caller-owned output (out=), and normals carried in the same pass
(Deformer.deform_with_normals) against the separate calls and a numpy reference."""

import numpy as np
import pytest
from reference import falloff

import metadeform as md


def _mixed():
    """Fast forms (euclidean point and segment, Wyvill and Murakami, with and without plateau)
    beside generic kinds and metrics, overlapping."""
    return md.Deformer(
        [
            md.Point(center=[0, 0, 0], radius=0.6, offset=[0.1, 0, 0.05]),
            md.Point(center=[0.3, 0, 0], radius=0.5, offset=[0, 0.08, 0], potential="murakami"),
            md.Point(center=[0, 0.3, 0], radius=0.5, plateau=0.1, offset=[0, 0, 0.07]),
            md.Segment(start=[-0.5, 0, 0], end=[0.5, 0.2, 0], radius=0.4, offset=[0, 0.05, 0]),
            md.Point(center=[0, 0, 0.2], radius=0.5, offset=[0.05, 0, 0], metric="manhattan"),
            md.Polygon(vertices=[[0, 0, 0], [0.5, 0, 0], [0.5, 0.5, 0]], radius=0.3, offset=[0, 0, 0.05]),
        ]
    )


def test_weights_scale_the_displacement_and_zero_is_bit_identical(rng):
    d = _mixed()
    pts = rng.uniform(-0.8, 0.8, (5000, 3))
    pts[:10] = -0.0  # signed zeros stay signed where the weight is 0
    w = rng.random(5000)
    w[:100] = 0.0
    w[100:200] = 1.0
    disp = d.displacement(pts)
    got = d(pts, weights=w)
    np.testing.assert_allclose(got, pts + w[:, None] * disp, rtol=0, atol=1e-15)
    assert got[:100].tobytes() == pts[:100].tobytes()
    assert np.array_equal(got[100:200], d(pts[100:200]))
    np.testing.assert_allclose(d.displacement(pts, weights=w), w[:, None] * disp, rtol=0, atol=1e-16)


def test_weights_in_the_jacobian_and_normals(rng):
    d = _mixed()
    pts = rng.uniform(-0.5, 0.5, (500, 3))
    w = rng.random(500)
    jac = d.jacobian(pts)
    np.testing.assert_allclose(d.jacobian(pts, weights=w), np.eye(3) + w[:, None, None] * (jac - np.eye(3)))
    # finite differences of P + w d(P) with w held fixed
    h = 1e-6
    fd = np.stack([(d(pts + h * e, weights=w) - d(pts - h * e, weights=w)) / (2 * h) for e in np.eye(3)], axis=2)
    np.testing.assert_allclose(d.jacobian(pts, weights=w), fd, atol=1e-6)


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.full(3, 0.5), r"weights: expected shape \(4,\)"),
        ([0, 0.5, 1.5, 1], r"weights\[2\]: must be in \[0, 1\], got 1.5"),
        ([0, np.nan, 1, 1], r"weights\[1\]"),
    ],
)
def test_bad_weights(bad, match):
    d = md.Deformer([md.Point(center=[0, 0, 0], radius=1, offset=[0.1, 0, 0])])
    with pytest.raises(md.InputError, match=match):
        d(np.zeros((4, 3)), weights=bad)


def test_out_is_reused_and_may_be_the_input(rng):
    d = _mixed()
    pts = rng.uniform(-0.8, 0.8, (3000, 3))
    want = d(pts)
    out = np.empty_like(pts)
    assert d(pts, out=out) is out and np.array_equal(out, want)
    inplace = pts.copy()
    assert d(inplace, out=inplace) is inplace and np.array_equal(inplace, want)
    f32 = pts.astype(np.float32)
    o32 = np.empty_like(f32)
    assert d(f32, out=o32) is o32 and np.array_equal(o32, d(f32))
    disp = np.empty_like(pts)
    assert d.displacement(pts, out=disp) is disp and np.array_equal(disp, d.displacement(pts))


@pytest.mark.parametrize(
    "out, match",
    [
        (np.empty((10, 3), np.float32), "out: expected a float64 array of shape"),
        (np.empty((9, 3)), "out: expected a float64 array of shape"),
        (np.empty((3, 10)).T, "out: must be C-contiguous"),
        ([[0, 0, 0]] * 10, "out: expected a numpy array"),
    ],
)
def test_bad_out(out, match):
    d = md.Deformer([md.Point(center=[0, 0, 0], radius=1, offset=[0.1, 0, 0])])
    with pytest.raises(md.InputError, match=match):
        d(np.zeros((10, 3)), out=out)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_deform_with_normals_equals_the_separate_calls(rng, dtype):
    d = _mixed()
    pts = rng.uniform(-0.8, 0.8, (4000, 3)).astype(dtype)
    nrm = rng.normal(size=(4000, 3)).astype(dtype)
    nrm[:5] = 0
    moved, normals = d.deform_with_normals(pts, nrm)
    assert moved.dtype == dtype and normals.dtype == dtype
    assert np.array_equal(moved, d(pts))
    tol = 1e-12 if dtype == np.float64 else 2e-6
    np.testing.assert_allclose(normals, d.transform_normals(pts, nrm), rtol=0, atol=tol)
    assert not normals[:5].any()
    far = (d.jacobian(pts) == np.eye(3)).all(axis=(1, 2))  # beyond every constraint: bit-identical
    assert far.any() and normals[far].tobytes() == nrm[far].tobytes()
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), np.linalg.norm(nrm, axis=1), rtol=1e-5)


def test_deform_with_normals_against_numpy_reference(rng):
    """One point constraint, Wyvill: J = I + dD grad f^T, n' ~ J^-T n (numpy's inverse)."""
    c, R, off = np.array([0.1, 0, 0]), 0.7, np.array([0.05, 0.1, -0.05])
    d = md.Deformer([md.Point(center=c, radius=R, offset=off)])
    pts = rng.uniform(-0.5, 0.5, (300, 3))
    nrm = rng.normal(size=(300, 3))
    r = np.linalg.norm(pts - c, axis=1)
    h = 1e-7
    df = (falloff(r + h, R) - falloff(r - h, R)) / (2 * h)
    grad = df[:, None] * (pts - c) / r[:, None]
    J = np.eye(3) + off[None, :, None] * grad[:, None, :]
    ref = np.einsum("nba,nb->na", np.linalg.inv(J), nrm)
    ref *= (np.linalg.norm(nrm, axis=1) / np.linalg.norm(ref, axis=1))[:, None]
    moved, normals = d.deform_with_normals(pts, nrm)
    np.testing.assert_allclose(moved, pts + falloff(r, R)[:, None] * off, atol=1e-14)
    np.testing.assert_allclose(normals, ref, atol=1e-6)


def test_deform_with_normals_weights_and_in_place(rng):
    d = _mixed()
    pts = rng.uniform(-0.8, 0.8, (2000, 3))
    nrm = rng.normal(size=(2000, 3))
    w = rng.random(2000)
    w[:50] = 0
    moved, normals = d.deform_with_normals(pts, nrm, weights=w)
    np.testing.assert_allclose(normals, d.transform_normals(pts, nrm, weights=w), atol=1e-12)
    assert np.array_equal(moved, d(pts, weights=w))
    assert normals[:50].tobytes() == nrm[:50].tobytes()
    p2, n2 = pts.copy(), nrm.copy()
    a, b = d.deform_with_normals(p2, n2, out=p2, out_normals=n2)
    assert a is p2 and b is n2 and np.array_equal(p2, d(pts)) and np.array_equal(n2, d.deform_with_normals(pts, nrm)[1])


def test_deform_with_normals_bad_shape():
    d = md.Deformer([md.Point(center=[0, 0, 0], radius=1, offset=[0.1, 0, 0])])
    with pytest.raises(md.InputError, match=r"normals: expected shape \(4, 3\)"):
        d.deform_with_normals(np.zeros((4, 3)), np.zeros((3, 3)))


def test_deform_with_normals_mixed_dtypes(rng):
    d = _mixed()
    pts = rng.uniform(-0.8, 0.8, (1000, 3))
    nrm = rng.normal(size=(1000, 3)).astype(np.float32)
    moved, normals = d.deform_with_normals(pts, nrm)
    assert moved.dtype == np.float64 and normals.dtype == np.float32
    np.testing.assert_allclose(normals, d.transform_normals(pts, nrm), atol=2e-6)


def test_float32_precision_within_2_ulp_of_float64(rng):
    pts = rng.random((200_000, 3)).astype(np.float32)
    cs = [
        md.Point(center=c, radius=0.3, offset=o)
        for c, o in zip(rng.uniform(0.2, 0.8, (4, 3)), rng.uniform(-0.05, 0.05, (4, 3)))
    ]
    cs.append(
        md.Segment(start=[0.1, 0.2, 0.3], end=[0.8, 0.7, 0.5], radius=0.2, offset=[0.02, 0, 0.01], potential="murakami")
    )
    cs += [  # and the radial profiles: a Bezier potential, a plateau, Nishimura's
        md.Point(
            center=[0.4, 0.5, 0.5], radius=0.3, offset=[0.02, 0, 0.01], potential={"bezier": [1, 0.8, -0.2, 0.1, 0]}
        ),
        md.Point(center=[0.6, 0.5, 0.5], radius=0.3, plateau=0.1, offset=[0, 0.02, 0]),
        md.Segment(start=[0.1, 0.1, 0.1], end=[0.9, 0.9, 0.9], radius=0.2, offset=[0, 0, 0.02], potential="nishimura"),
    ]
    d64, d32 = md.Deformer(cs), md.Deformer(cs, precision="float32")
    a, b = d64(pts), d32(pts)
    assert b.dtype == np.float32 and not np.array_equal(a, b)  # the float32 path ran
    err = np.abs(a.astype(np.float64) - b)
    assert err.max() <= 2 * np.spacing(np.abs(pts).max())  # in ulp of the cloud's scale
    own = err / np.spacing(np.maximum(np.abs(a), np.abs(pts)))
    assert (own <= 2).mean() > 0.999  # and of the coordinate itself, but near 0
    still = (a == pts).all(axis=1)
    assert still.any() and b[still].tobytes() == pts[still].tobytes()
    # float64 points and other kinds are unaffected by the option
    p64 = pts.astype(np.float64)
    assert np.array_equal(d32(p64), d64(p64))
    with pytest.raises(md.InputError, match="precision: expected 'float64' or 'float32'"):
        md.Deformer(cs, precision="half")


_POLYNOMIAL = [
    md.Point(center=[0.2, 0.3, 0.4], radius=0.3, offset=[0.01, 0.02, -0.01]),
    md.Point(center=[0.7, 0.6, 0.5], radius=0.3, offset=[0.01, 0.02, -0.01]),
    md.Segment(start=[0, 0, 0], end=[1, 1, 0.5], radius=0.2, offset=[0.03, 0, 0.01], potential="murakami"),
    md.Point(center=[0.5, 0.5, 0.5], radius=0.4, offset=[0, 0, 0.05], potential="murakami"),
]
_RADIAL = [  # plateaus and the potentials that are not polynomials of t^2
    md.Point(center=[0.3, 0.3, 0.3], radius=0.4, plateau=0.1, offset=[0.02, 0, 0]),
    md.Point(center=[0.6, 0.4, 0.5], radius=0.3, offset=[0, 0.02, 0], potential="linear"),
    md.Point(center=[0.5, 0.7, 0.5], radius=0.3, offset=[0, 0, 0.02], potential="nishimura"),
    md.Point(center=[0.4, 0.5, 0.6], radius=0.35, offset=[0.01, 0.01, 0], potential={"bezier": [1, 1, 0, 0]}),
    md.Segment(start=[0, 1, 0], end=[1, 0, 1], radius=0.25, plateau=0.05, offset=[0, 0.01, 0.02], potential="murakami"),
    md.Point(center=[0.5, 0.5, 0.2], radius=0.3, offset=[0.02, 0, 0], potential={"bezier": [1, 0.8, -0.2, 0.1, 0]}),
]


def _reference(pts, cs):
    """Paper eq. 3 in numpy for point and segment constraints (any potential, plateaus)."""
    from reference import falloff

    ref = pts.astype(np.float64).copy()
    for c in cs:
        if c.kind == "point":
            r = np.linalg.norm(pts - c.center, axis=1)
        else:
            dd = c.end - c.start
            t = np.clip(((pts - c.start) @ dd) / (dd @ dd), 0, 1)
            r = np.linalg.norm(pts - (c.start + t[:, None] * dd), axis=1)
        ref += falloff(r, c.radius, c.to_dict().get("potential", "wyvill"), c.plateau)[:, None] * c.offset
    return ref


# blocks whose constraints are all points of one form take loops compiled for it
_POINTS = {
    f"{pot} points": [
        md.Point(center=c, radius=0.3, offset=[0.01, 0.02, -0.01], potential=pot)
        for c in ([0.2, 0.3, 0.4], [0.7, 0.6, 0.5], [0.5, 0.5, 0.5])
    ]
    for pot in ("wyvill", "murakami")
} | {"radial points": [c for c in _RADIAL if c.kind == "point"]}


@pytest.mark.parametrize("order", ["random", "scan"])  # scan order: blocks cull constraints
@pytest.mark.parametrize("cs", [_POLYNOMIAL, _RADIAL, *_POINTS.values()], ids=["polynomial", "radial", *_POINTS])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_block_kernel_and_per_point_pass_agree_bitwise(rng, dtype, cs, order):
    """A few euclidean point and segment constraints take the vectorized block kernels (with and
    without normals); the per-point loop gives the same bits for the positions."""
    pts = rng.random((50_000, 3)).astype(dtype)
    if order == "scan":
        pts = np.ascontiguousarray(pts[np.lexsort((pts[:, 0], np.floor(pts[:, 1] * 50)))])
    nrm = rng.normal(size=pts.shape).astype(dtype)
    d = md.Deformer(cs)
    # a far constraint of a generic kind sends every point through the per-point loop
    far = md.Deformer([*cs, md.Point(center=[9, 9, 9], radius=0.1, offset=[0.01, 0, 0], metric="manhattan")])
    w = rng.random(len(pts))
    assert np.array_equal(d(pts), far(pts))
    assert np.array_equal(d(pts, weights=w), far(pts, weights=w))
    moved, normals = d.deform_with_normals(pts, nrm)
    far_moved, far_normals = far.deform_with_normals(pts, nrm)
    # (to an ulp: where FMA is contracted, the AVX2 and AVX-512 kernels and a native build, the
    # pass with normals and the one without can round a radial profile's term differently)
    np.testing.assert_array_max_ulp(moved, d(pts), maxulp=1)
    np.testing.assert_array_max_ulp(far_moved, moved, maxulp=1)
    np.testing.assert_allclose(normals, far_normals, rtol=0, atol=1e-12 if dtype == np.float64 else 1e-6)
    still = (far.jacobian(pts) == np.eye(3)).all(axis=(1, 2))
    assert still.any() and normals[still].tobytes() == nrm[still].tobytes()
    assert np.array_equal(d.deform_with_normals(pts, nrm, weights=w)[0], d(pts, weights=w))
    # and both against the numpy reference of paper eq. 3
    np.testing.assert_allclose(d(pts), _reference(pts, cs), atol=1e-12 if dtype == np.float64 else 2e-7)
    assert np.array_equal(d(pts, weights=w), d.deform_with_normals(pts, nrm, weights=w)[0])


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_nonfinite_points_keep_their_normals(rng, dtype):
    """A NaN or infinite point does not move, and its normal comes back bit-identical, in the block
    kernel (few fast constraints) as in the per-point pass (many generic ones)."""
    for d in (md.Deformer([md.Point(center=[0, 0, 0], radius=0.6, offset=[0.1, 0, 0.05])]), _mixed()):
        pts = rng.uniform(-0.5, 0.5, (1000, 3)).astype(dtype)
        pts[::7, 0] = np.nan
        pts[3::7, 1] = np.inf
        nrm = rng.normal(size=(1000, 3)).astype(dtype)
        moved, carried = d.deform_with_normals(pts, nrm)
        bad = ~np.isfinite(pts).all(axis=1)
        assert carried[bad].tobytes() == nrm[bad].tobytes()
        assert moved[bad].tobytes() == pts[bad].tobytes()
        np.testing.assert_allclose(carried, d.transform_normals(pts, nrm), rtol=1e-5 if dtype == np.float32 else 1e-12)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_large_outputs_written_whole_lines_agree_bitwise(rng, dtype):
    """Outputs of 8 MiB and more are written in whole cache lines (non-temporal stores after a
    short first block that reaches the first line boundary): at every alignment of out, with
    weights, as displacements, and with blocks culled (scan order), the same bits as the per-point
    loop."""
    n = (9 << 20) // (3 * np.dtype(dtype).itemsize) + 5  # over the threshold, not a multiple of a block
    pts = rng.random((n, 3)).astype(dtype)
    pts = np.ascontiguousarray(pts[np.lexsort((pts[:, 0], np.floor(pts[:, 1] * 50)))])
    pts[7] = np.nan
    w = rng.random(n)
    prec = "float32" if dtype == np.float32 else "float64"
    d = md.Deformer(_POLYNOMIAL, precision=prec)

    def chunked(f, **kw):  # calls on outputs far under the threshold
        return np.concatenate([f(pts[i : i + 50_000], **{k: v[i : i + 50_000] for k, v in kw.items()})
                               for i in range(0, n, 50_000)])  # fmt: skip

    want, want_w, want_d = chunked(d), chunked(d, weights=w), chunked(d.displacement)
    if dtype == np.float64:  # and the per-point loop (float64 arithmetic only)
        generic = md.Point(center=[9, 9, 9], radius=0.1, offset=[0.01, 0, 0], metric="manhattan")
        far = md.Deformer([*_POLYNOMIAL, generic])
        assert np.array_equal(far(pts), want, equal_nan=True)
    buf = np.empty(3 * n + 16, dtype=dtype)
    for shift in range(0, 16, 3):  # element offsets: every alignment to a 64-byte line
        out = buf[shift : shift + 3 * n].reshape(n, 3)
        assert np.array_equal(d(pts, out=out), want, equal_nan=True)
        assert np.array_equal(d(pts, weights=w, out=out), want_w, equal_nan=True)
        assert np.array_equal(d.displacement(pts, out=out), want_d)
    inplace = pts.copy()  # out = points: every vector is read before its lines are written
    assert np.array_equal(d(inplace, out=inplace), want, equal_nan=True)
    assert (want[1:] != pts[1:]).any(axis=1).mean() > 0.3 and np.isnan(want[7]).all()


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("layout", ["strided", "fortran", "offset columns", "contiguous"])
def test_block_kernel_any_layout_agrees_with_per_point_loop(rng, dtype, layout):
    """Points and normals of any memory layout (copied per block into the kernel's own) give the
    per-point loop's bits: positions, weighted positions, displacements, and (to rounding) normals;
    sizes that end inside a vector of lanes."""
    generic = md.Point(center=[9, 9, 9], radius=0.1, offset=[0.01, 0, 0], metric="manhattan")
    for n in (1, 7, 17, 1001, 2 * 4096 + 3):
        base = rng.random((2 * n, 6)).astype(dtype)
        pts = {
            "strided": base[::2, :3],
            "fortran": np.asfortranarray(base[:n, :3]),
            "offset columns": base[:n, 1:4],
            "contiguous": np.ascontiguousarray(base[:n, :3]),
        }[layout]
        nrm = np.asfortranarray(rng.normal(size=(n, 3)).astype(dtype))
        w = rng.random(n)
        cs = _RADIAL[:3] + _POLYNOMIAL[2:]
        d, far = md.Deformer(cs), md.Deformer([*cs, generic])
        assert np.array_equal(d(pts), far(pts))
        assert np.array_equal(d(pts, weights=w), far(pts, weights=w))
        assert np.array_equal(d.displacement(pts), far.displacement(pts))
        (m1, n1), (m2, n2) = d.deform_with_normals(pts, nrm, weights=w), far.deform_with_normals(pts, nrm, weights=w)
        assert np.array_equal(m1, m2)
        np.testing.assert_allclose(n1, n2, rtol=0, atol=1e-6 if dtype == np.float32 else 1e-12)


_CURVES = [  # Bezier curves: cubic (planar and not), quadratic, degree 5 (beyond the Newton limit)
    md.Bezier(control_points=[[0.2, 0.5, 0.5], [0.4, 0.7, 0.5], [0.6, 0.3, 0.5], [0.8, 0.5, 0.5]], radius=0.2,
              offset=[0, 0, 0.02]),
    md.Bezier(control_points=[[0.1, 0.1, 0.1], [0.9, 0.2, 0.4], [0.1, 0.8, 0.6], [0.7, 0.9, 0.9]], radius=0.15,
              offset=[0.01, -0.01, 0.01], plateau=0.03, potential="nishimura"),
    md.Bezier(control_points=[[0.3, 0.2, 0.8], [0.5, 1.2, 0.8], [0.7, 0.2, 0.8]], radius=0.1, offset=[0, 0.02, 0],
              potential="murakami"),
    md.Bezier(control_points=[[0, 0.5, 0.2], [0.2, 0.9, 0.3], [0.4, 0.1, 0.2], [0.6, 0.9, 0.3], [0.8, 0.1, 0.2],
                              [1, 0.5, 0.3]], radius=0.12, offset=[0.02, 0, 0], potential={"bezier": [1, 0.7, 0.2, 0]}),
]  # fmt: skip


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.slow
def test_bezier_curves_in_the_block_kernel(rng, dtype):
    """Up to four Bezier curves (beside points) take the block kernel, their nearest points found a
    vector of points at a time: the same bits as the per-point loop, for positions, weights and
    displacements; normals to rounding; and the numpy reference's distances (paper section 1)."""
    from reference import bezier_curve_distance, bezier_eval

    on = np.concatenate([bezier_eval(np.asarray(c.control_points), rng.random(200)) for c in _CURVES])
    pts = np.concatenate([rng.random((40_000, 3)), on, on + rng.normal(0, 0.01, on.shape)]).astype(dtype)
    pts[5] = np.nan
    pts[6] = np.asarray(_CURVES[0].control_points[0])  # an end point exactly
    cs = [*_CURVES, md.Point(center=[0.5, 0.5, 0.5], radius=0.3, offset=[0, 0, 0.01])]
    d = md.Deformer(cs)
    far = md.Deformer([*cs, md.Point(center=[9, 9, 9], radius=0.1, offset=[0.01, 0, 0], metric="manhattan")])
    w = rng.random(len(pts))
    want = far(pts)
    assert np.array_equal(d(pts), want, equal_nan=True)
    assert np.array_equal(d(pts, weights=w), far(pts, weights=w), equal_nan=True)
    assert np.array_equal(d.displacement(pts), far.displacement(pts), equal_nan=True)
    for view in (np.asfortranarray(pts), np.repeat(pts, 2, axis=0)[::2]):  # other layouts, the same bits
        assert np.array_equal(d(view), want, equal_nan=True)
    nrm = rng.normal(size=pts.shape).astype(dtype)
    moved, normals = d.deform_with_normals(pts, nrm)
    assert np.array_equal(moved, want, equal_nan=True)
    np.testing.assert_allclose(normals, far.deform_with_normals(pts, nrm)[1], rtol=0,
                               atol=1e-12 if dtype == np.float64 else 1e-6)  # fmt: skip
    # the reference: eq. 3 with the curves' exact distances
    ok = np.isfinite(pts).all(axis=1)
    ok[:40_000] &= np.arange(40_000) % 8 == 0  # an eighth of the random points (the reference takes its time)
    p = pts[ok].astype(np.float64)
    ref = p.copy()
    for c in cs:
        if c.kind == "bezier":
            r = bezier_curve_distance(p, np.asarray(c.control_points))
        else:
            r = np.linalg.norm(p - c.center, axis=1)
        ref += falloff(r, c.radius, c.to_dict().get("potential", "wyvill"), c.plateau)[:, None] * c.offset
    np.testing.assert_allclose(want[ok], ref, atol=1e-12 if dtype == np.float64 else 2e-7)
    assert want[5].tobytes() == pts[5].tobytes()
    assert (want[:40_000] != pts[:40_000]).any(axis=1).mean() > 0.2
    # float32 arithmetic (the offsets rounded to float): within float32 rounding of the float64 result
    if dtype == np.float32:
        f32 = md.Deformer(cs, precision="float32")(pts)
        np.testing.assert_allclose(f32, want, rtol=0, atol=4e-7)
    # a fifth curve: the per-point loop, the same reference
    five = md.Deformer([*cs, md.Bezier(control_points=[[5, 5, 5], [6, 6, 6]], radius=0.1, offset=[0, 0, 0.01])])
    assert np.array_equal(five(pts), want, equal_nan=True)


@pytest.mark.parametrize("curve", range(len(_CURVES)))
@pytest.mark.slow
def test_bezier_curve_nearest_point_is_stationary(rng, curve):
    """The curve's nearest point itself, read back from the Jacobian (J - I = o grad f, grad f along
    p - B(u*)): B(u*) lies on the curve at the reference distance from p, and p - B(u*) is
    perpendicular to B'(u*) (to first order in u*: the distance alone is second order)."""
    from reference import bezier_curve_distance, bezier_eval

    c = _CURVES[curve]
    ctrl = np.asarray(c.control_points)
    one = md.Bezier(control_points=c.control_points, radius=c.radius, offset=[0, 0, 0.01])
    d = md.Deformer([one])
    pts = bezier_eval(ctrl, rng.random(3000)) + rng.normal(0, c.radius / 2, (3000, 3))
    r = bezier_curve_distance(pts, ctrl)
    J = d.jacobian(pts)
    grad = (J[:, 2, :] - [0, 0, 1]) / 0.01
    g = np.linalg.norm(grad, axis=1)
    use = (r < 0.9 * c.radius) & (r > 1e-3) & (g > 1e-6)
    assert use.sum() > 1000
    q = pts[use] + r[use, None] * grad[use] / g[use, None]  # f decreases away from the curve
    # the parameter of q on the curve: dense samples, then Newton on |B(u) - q|^2
    us = np.linspace(0, 1, 4001)
    u = us[np.argmin(((bezier_eval(ctrl, us)[None] - q[:, None]) ** 2).sum(-1), axis=1)]
    for _ in range(30):
        b, b1, b2 = bezier_eval(ctrl, u, derivatives=True)
        h, dh = ((b - q) * b1).sum(1), (b1 * b1).sum(1) + ((b - q) * b2).sum(1)
        u = np.clip(u - h / dh, 0, 1)
    b, b1, _ = bezier_eval(ctrl, u, derivatives=True)
    assert np.abs(b - q).max() < 1e-9  # on the curve
    inner = (u > 1e-9) & (u < 1 - 1e-9)
    cos = np.abs(((pts[use] - q) * b1).sum(1)) / (r[use] * np.linalg.norm(b1, axis=1))
    assert cos[inner].max() < 1e-9


def test_bezier_curves_in_scan_order(rng):
    """Points in scan order: blocks cull the curves they do not meet, and a curve's offsets are
    computed from the first block it meets; the same bits as the per-point loop."""
    pts = rng.random((60_000, 3))
    pts = np.ascontiguousarray(pts[np.lexsort((pts[:, 0], np.floor(pts[:, 1] * 50), np.floor(pts[:, 2] * 20)))])
    cs = [_CURVES[0], _CURVES[2], md.Point(center=[0.5, 0.5, 0.5], radius=0.2, offset=[0, 0.01, 0])]
    far = md.Deformer([*cs, md.Point(center=[9, 9, 9], radius=0.1, offset=[0.01, 0, 0], metric="manhattan")])
    d = md.Deformer(cs)
    want = far(pts)
    assert np.array_equal(d(pts), want)
    assert np.array_equal(d(pts[7:]), want[7:])  # blocks starting elsewhere
    assert (want != pts).any(axis=1).mean() > 0.05


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_sixteen_small_constraints_agree_bitwise(rng, dtype):
    """Sixteen small constraints on random-order points: every block meets them all, and where the
    vectors are narrow (AVX2, SSE) such blocks go point by point through the index; either way the
    same bits as the per-point loop, with normals to rounding."""
    cs = [md.Point(center=c, radius=0.03, offset=[0.002, 0, 0.003]) for c in rng.uniform(0.1, 0.9, (12, 3))]
    cs += [md.Segment(start=s, end=s + 0.05, radius=0.02, offset=[0, 0.002, 0]) for s in rng.uniform(0.1, 0.8, (4, 3))]
    pts = rng.random((30_000, 3)).astype(dtype)
    nrm = rng.normal(size=pts.shape).astype(dtype)
    d = md.Deformer(cs)
    far = md.Deformer([*cs[:-1], md.Point(center=[9, 9, 9], radius=0.1, offset=[0.01, 0, 0], metric="manhattan")])
    near = md.Deformer(cs[:-1])  # the same constraints as far but the generic one: the fast passes
    w = rng.random(len(pts))
    assert np.array_equal(near(pts), far(pts)) and np.array_equal(near(pts, weights=w), far(pts, weights=w))
    moved, normals = d.deform_with_normals(pts, nrm)
    assert np.array_equal(moved, d(pts))
    np.testing.assert_allclose(
        normals, d.transform_normals(pts, nrm), rtol=0, atol=1e-12 if dtype == np.float64 else 1e-6
    )
    assert (d(pts) != pts).any(axis=1).mean() > 0.001


def _small_mixed(rng):
    """Small constraints of every fast form: radial profiles (a Bezier potential, linear,
    Nishimura, a plateau), polynomial ones, a segment and a curve."""
    cs = [
        md.Point(center=c, radius=0.08, offset=[0.002, 0.001, 0.003], potential=p)
        for c, p in zip(
            rng.uniform(0.1, 0.9, (6, 3)),
            [{"bezier": [1, 1, 0, 0]}, "linear", "nishimura", {"bezier": [1, 0.8, -0.2, 0.1, 0]}, "wyvill", "murakami"],
        )
    ]
    cs += [md.Point(center=[0.5, 0.5, 0.5], radius=0.1, plateau=0.03, offset=[0, 0.004, 0])]
    cs += [
        md.Segment(start=[0.2, 0.2, 0.7], end=[0.4, 0.3, 0.7], radius=0.06, offset=[0, 0, 0.003], potential="linear")
    ]
    cs += [md.Bezier(control_points=[[0.6, 0.2, 0.2], [0.7, 0.4, 0.3], [0.8, 0.2, 0.4]], radius=0.05,
                     offset=[0.003, 0, 0], potential={"bezier": [1, 1, 0, 0]})]  # fmt: skip
    return cs


@pytest.mark.parametrize("order", ["random", "scan"])
@pytest.mark.parametrize("n", [4099, 30_000])  # not a multiple of a vector, a sub-block or a block
def test_radial_profiles_gathered_where_few_points_reach_agree_bitwise(rng, order, n):
    """Small radial constraints (a Bezier potential, linear, Nishimura, a plateau) beside polynomial
    ones and a curve: blocks whose constraints cover little of them take the square roots and
    profiles at the points in reach only; the same bits as the per-point loop (with weights, as
    displacements, from Fortran-order and float32 points, with NaN points), and the reference's."""
    cs = _small_mixed(rng)
    pts = rng.random((n, 3))
    if order == "scan":
        pts = np.ascontiguousarray(pts[np.lexsort((pts[:, 0], np.floor(pts[:, 1] * 50)))])
    pts[11] = np.nan
    d = md.Deformer(cs)
    far = md.Deformer([*cs, md.Point(center=[9, 9, 9], radius=0.1, offset=[0.01, 0, 0], metric="manhattan")])
    w = rng.random(n)
    want = far(pts)
    assert np.array_equal(d(pts), want, equal_nan=True)
    assert np.array_equal(d(pts, weights=w), far(pts, weights=w), equal_nan=True)
    # (displacements to rounding: a segment's offset may differ by an ulp between the vector and
    # the scalar code, which p + d absorbs)
    np.testing.assert_allclose(d.displacement(pts), far.displacement(pts), rtol=0, atol=1e-17)
    assert np.array_equal(d(np.asfortranarray(pts)), want, equal_nan=True)
    p32 = pts.astype(np.float32)
    assert np.array_equal(d(p32), far(p32), equal_nan=True)
    # float32 arithmetic takes the pass too: within 2 ulp of the cloud's scale of float64's
    err = np.abs(md.Deformer(cs, precision="float32")(p32) - d(p32).astype(np.float64))
    assert np.nanmax(err) <= 2 * np.spacing(np.float32(1)) and np.isnan(err[11]).all()
    ref = _reference(pts, cs[:-1])  # the curve's distances are checked against the reference elsewhere
    cp = np.array(cs[-1].control_points)
    near_curve = ((pts > cp.min(axis=0) - 0.05) & (pts < cp.max(axis=0) + 0.05)).all(axis=1)
    ok = np.isfinite(pts).all(axis=1) & ~near_curve
    np.testing.assert_allclose(d(pts)[ok], ref[ok], atol=1e-12)
    assert np.isnan(d(pts)[11]).all()
    assert ((want != pts).any(axis=1) & ok).mean() > 0.01


@pytest.mark.parametrize("order", ["random", "scan"])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_normals_through_the_points_in_reach_agree(rng, dtype, order):
    """With normals, blocks whose constraints cover little of them take every constraint at its
    in-reach points only (J - I summed there, the bent normals transformed a vector at a time):
    the positions bit for bit those of the call without normals, the normals those of the
    per-point pass (with weights too), bit-identical where J = I, and J^-T n of the Jacobian."""
    cs = _small_mixed(rng)
    n = 30_011
    pts = rng.random((n, 3)).astype(dtype)
    if order == "scan":
        pts = np.ascontiguousarray(pts[np.lexsort((pts[:, 0], np.floor(pts[:, 1] * 50)))])
    pts[5] = np.nan
    nrm = rng.normal(size=pts.shape).astype(dtype)
    nrm[7] = 0  # a zero normal stays zero
    d = md.Deformer(cs)
    far = md.Deformer([*cs, md.Point(center=[9, 9, 9], radius=0.1, offset=[0.01, 0, 0], metric="manhattan")])
    w = rng.random(n)
    w[::5] = 0
    tol = 1e-12 if dtype == np.float64 else 1e-6
    for kw in ({}, {"weights": w}):
        moved, normals = d.deform_with_normals(pts, nrm, **kw)
        assert np.array_equal(moved, d(pts, **kw), equal_nan=True)
        far_moved, far_normals = far.deform_with_normals(pts, nrm, **kw)
        # (an ulp apart where a segment's offset is, see above, and a weight keeps it)
        np.testing.assert_allclose(moved, far_moved, rtol=0, atol=1e-15 if dtype == np.float64 else 0)
        np.testing.assert_allclose(normals, far_normals, rtol=0, atol=tol)
        np.testing.assert_allclose(normals, d.transform_normals(pts, nrm, **kw), rtol=0, atol=tol)
        still = (far.jacobian(pts, **kw) == np.eye(3)).all(axis=(1, 2))
        assert still.mean() > 0.3 and (~still).mean() > 0.01
        assert normals[still].tobytes() == nrm[still].tobytes()
        assert not normals[7].any() and normals[5].tobytes() == nrm[5].tobytes()
        p2, n2 = pts.copy(), nrm.copy()  # in place: the same bits
        d.deform_with_normals(p2, n2, out=p2, out_normals=n2, **kw)
        assert np.array_equal(p2, moved, equal_nan=True) and np.array_equal(n2, normals, equal_nan=True)


@pytest.mark.parametrize("radius", [0.3, 0.7, 1 / 3, 1e-3])
@pytest.mark.parametrize("potential", ["wyvill", {"bezier": [1, 1, 0, 0]}])
def test_reach_decided_as_the_per_point_pass_at_the_radius(radius, potential):
    """Points a few ulps either side of the radius, every other one far in a wide box: the
    vectorized passes (the kernel, the radial pass, every constraint at its in-reach points)
    decide who is in reach as the per-point pass does (t^2 < 1): the displacements bit for bit,
    some of them non-zero and some zero."""
    k = np.arange(-3000, 3001)
    edge = np.zeros((len(k), 3))
    edge[:, 0] = radius + k * np.spacing(radius)
    edge = np.concatenate([edge, edge[:, [1, 0, 2]], -edge])
    pts = np.empty((2 * len(edge), 3))
    pts[0::2] = edge
    pts[1::2] = np.random.default_rng(7).uniform(-10, 10, edge.shape)
    cs = [md.Point(center=[0, 0, 0], radius=radius, offset=[0, 0, 0.1 * radius], potential=potential)]
    cs += [
        md.Point(center=[3 * c - 4.5, 5, 5], radius=radius, offset=[0.1 * radius, 0, 0], potential=potential)
        for c in range(4)
    ]
    far = md.Point(center=[9, 9, 9], radius=0.1, offset=[0.01, 0, 0], metric="manhattan")
    for group in (cs[:1], cs):
        got = md.Deformer(group).displacement(pts)
        want = md.Deformer([*group, far]).displacement(pts)
        assert got.tobytes() == want.tobytes()
        assert (got[:, 2] != 0).any() and (got[:, 2] == 0).any()
