"""The pymeshlab MeshSet adapter (metadeform_meshlab) and the core's shim metadeform.meshlab."""

from __future__ import annotations

import importlib
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import metadeform as md
from metadeform.errors import InputError, MissingDependencyError

pymeshlab = pytest.importorskip("pymeshlab")
pytestmark = pytest.mark.meshlab

import metadeform_meshlab._adapter as adapter  # noqa: E402  (see conftest.py)
from metadeform_meshlab import bench_rows, deform_meshset  # noqa: E402
from metadeform_meshlab._adapter import selected_vertices  # noqa: E402

SPEC = {
    "constraints": [
        {
            "kind": "segment",
            "start": [0.0, 0.3, -0.45],
            "end": [0.0, 0.3, 0.35],
            "radius": 0.25,
            "offset": [0.0, 0.12, 0.0],
        },
        {
            "kind": "sphere",
            "center": [0.0, 0.25, 0.75],
            "sphere_radius": 0.05,
            "radius": 0.3,
            "offset": [0.05, 0.08, 0.1],
            "potential": "murakami",
        },
        {"kind": "point", "center": [0.1, -0.3, -0.6], "radii": [0.3, 0.2, 0.25], "offset": [0.03, 0.0, 0.02]},
    ]
}


def _decorate(ms, rng):
    """Give the current mesh colors, quality, selections and custom attributes."""
    m = ms.current_mesh()
    nv, nf = m.vertex_number(), m.face_number()
    ms.compute_color_by_function_per_vertex(x="255*(x>0)", y="128", z="200*(y>0)", a="255")
    ms.compute_color_by_function_per_face(r="255*(fi>100)", g="64", b="200", a="255")
    ms.compute_scalar_by_function_per_vertex(q="y*3+vi")
    ms.compute_scalar_by_function_per_face(q="fi*0.5")
    ms.compute_selection_by_condition_per_vertex(condselect="z>0.2")
    ms.compute_selection_by_condition_per_face(condselect="x0<0")
    m = ms.current_mesh()
    m.add_vertex_custom_scalar_attribute(rng.random(nv), "myvattr")
    m.add_face_custom_scalar_attribute(rng.random(nf), "myfattr")
    m.add_vertex_custom_point_attribute(rng.random((nv, 3)), "myvpoint")


def _snapshot(m):
    return {
        "faces": m.face_matrix().copy(),
        "vcolor": m.vertex_color_matrix().copy(),
        "fcolor": m.face_color_matrix().copy(),
        "vq": m.vertex_scalar_array().copy(),
        "fq": m.face_scalar_array().copy(),
        "vsel": m.vertex_selection_array().copy(),
        "fsel": m.face_selection_array().copy(),
        "myvattr": m.vertex_custom_scalar_attribute_array("myvattr").copy(),
        "myfattr": m.face_custom_scalar_attribute_array("myfattr").copy(),
        "myvpoint": m.vertex_custom_point_attribute_matrix("myvpoint").copy(),
    }


def _carried(d, points, normals):
    """Plain numpy reference of the adapter's normals: J^-T n, renormalized to unit length."""
    n = np.einsum("nji,nj->ni", np.linalg.inv(d.jacobian(points)), normals)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _moved(d, points, normals):
    """The positions the adapter writes with normals on: those of ``Deformer.deform_with_normals``
    (the same as ``Deformer.__call__`` up to the last bit of a double)."""
    moved = d.deform_with_normals(points, normals)[0]
    assert np.abs(moved - d(points)).max() <= 4e-16 * max(1.0, float(np.abs(points).max()))
    return moved


def _face_normals(m):
    """Unit face normals of a mesh's current geometry, in numpy."""
    v = m.vertex_matrix()[m.face_matrix()]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _grid_set(side=60, lift=0.0):
    """A MeshSet holding a wavy grid surface about the origin (no two vertices coincide)."""
    u = np.linspace(-1.0, 1.0, side)
    X, Y = np.meshgrid(u, u, indexing="ij")
    V = np.stack([X.ravel(), Y.ravel(), lift + 0.1 * np.sin(3 * X.ravel()) * np.cos(2 * Y.ravel())], axis=1)
    idx = np.arange(side * side).reshape(side, side)
    a, b, c, e = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, e], 1)]).astype(np.int32)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F))
    return ms


def test_adapter_deforms_and_keeps_attributes(cow_set):
    ms = cow_set
    _decorate(ms, np.random.default_rng(1))
    matrix = np.array([[1.0, 0, 0, 0.5], [0, 1, 0, 0], [0, 0, 1, -2], [0, 0, 0, 1]])
    ms.set_matrix(transformmatrix=matrix, freeze=False)  # a transform the mesh carries unfrozen
    m = ms.current_mesh()
    before_v = m.vertex_matrix().copy()
    before_n = m.vertex_normal_matrix().copy()
    keep = _snapshot(m)
    assert keep["vsel"].any() and not keep["vsel"].all() and keep["fsel"].any()

    d = md.Deformer.from_spec(SPEC)
    out = deform_meshset(ms, d)
    assert out.vertex_number() == len(before_v)

    expected = _moved(d, before_v, before_n)
    assert np.abs(before_v - expected).max() > 0.05
    np.testing.assert_array_equal(out.vertex_matrix(), expected)  # exactly the deformer's positions
    after = _snapshot(ms.current_mesh())
    for key, value in keep.items():
        np.testing.assert_array_equal(after[key], value, err_msg=key)
    np.testing.assert_array_equal(ms.current_mesh().transform_matrix(), matrix)
    box = ms.current_mesh().bounding_box()
    np.testing.assert_array_equal(box.min(), expected.min(axis=0))
    np.testing.assert_array_equal(box.max(), expected.max(axis=0))

    # normals: J^-T n, renormalized; face normals from the deformed faces
    got = ms.current_mesh().vertex_normal_matrix()
    assert np.abs(got - _carried(d, before_v, before_n)).max() < 1e-9
    assert np.allclose(np.linalg.norm(got, axis=1), 1.0)
    assert np.abs(ms.current_mesh().face_normal_matrix() - _face_normals(ms.current_mesh())).max() < 1e-9
    assert ms.mesh_number() == 1  # the helper cloud is gone


@pytest.mark.parametrize("lift", [0.5, 0.0])
def test_fast_route_sets_positions_and_normals_exactly(monkeypatch, lift):
    """No two vertices coincide: one morphing pass and one attribute transfer, nothing else (the
    deformer's q = p + d comes back from p + (q - p) exactly)."""
    ms = _grid_set(lift=lift)
    m = ms.current_mesh()
    before_v, before_n = m.vertex_matrix().copy(), m.vertex_normal_matrix().copy()
    spec = {
        "constraints": [
            {"kind": "point", "center": [0.15, -0.1, lift], "radius": 0.7, "offset": [-0.25, 0.1, -0.15]},
            {
                "kind": "segment",
                "start": [-0.8, 0.5, lift],
                "end": [0.4, 0.6, lift],
                "radius": 0.4,
                "offset": [0, 0, -0.2],
            },
        ]
    }
    d = md.Deformer.from_spec(spec)
    expected = _moved(d, before_v, before_n)
    assert adapter._morphs_needed(before_v, expected) == 1

    def refuse(*args):
        raise AssertionError("the fast route needed a fallback")

    monkeypatch.setattr(adapter, "_fix_normals", refuse)
    monkeypatch.setattr(adapter, "_place", refuse)
    calls, added = [], []
    apply_filter, add_mesh = pymeshlab.MeshSet.apply_filter, pymeshlab.MeshSet.add_mesh

    def record(self, name, **kwargs):
        calls.append((name, self.current_mesh_id()))
        return apply_filter(self, name, **kwargs)

    def count(self, mesh, *args, **kwargs):
        added.append(mesh.vertex_number())
        return add_mesh(self, mesh, *args, **kwargs)

    monkeypatch.setattr(pymeshlab.MeshSet, "apply_filter", record)
    monkeypatch.setattr(pymeshlab.MeshSet, "add_mesh", count)
    deform_meshset(ms, d)
    # one helper cloud, three filters; the transfer runs with the helper current (its selection,
    # not the mesh's two million faces', is counted afterwards)
    assert added == [len(before_v)]
    assert calls == [
        ("compute_coord_linear_morphing", 0),
        ("transfer_attributes_per_vertex", 1),
        ("delete_current_mesh", 1),
    ]
    m = ms.current_mesh()
    np.testing.assert_array_equal(m.vertex_matrix(), expected)
    assert np.abs(m.vertex_normal_matrix() - _carried(d, before_v, before_n)).max() < 1e-9
    assert np.abs(m.face_normal_matrix() - _face_normals(m)).max() < 1e-9
    box = m.bounding_box()
    np.testing.assert_array_equal(box.min(), expected.min(axis=0))
    np.testing.assert_array_equal(box.max(), expected.max(axis=0))
    with pytest.raises(pymeshlab.PyMeshLabException):
        m.vertex_custom_scalar_attribute_array(adapter._SEL)  # no scratch attribute was needed
    assert ms.mesh_number() == 1


def test_positions_the_first_pass_rounds_are_transferred_exactly():
    """New positions that are no p + d of the old ones (here: a third of the way through the
    origin) need more than one morphing pass; the attribute transfer sets them in one."""
    rng = np.random.default_rng(5)
    ms = _grid_set(side=40)
    m = ms.current_mesh()
    v = m.vertex_matrix().copy()
    new = v * -0.3 + rng.normal(size=v.shape) * 0.01
    nrm = rng.normal(size=v.shape)
    assert adapter._morphs_needed(v, new) == 2
    helper = adapter._add_cloud(ms, new, nrm)
    wrong = adapter._place_with_normals(ms, 0, v, new, nrm, helper)
    m = ms.mesh(0)
    assert not wrong.any()
    np.testing.assert_array_equal(m.vertex_matrix(), new)
    np.testing.assert_array_equal(m.vertex_normal_matrix(), nrm)
    assert np.abs(m.face_normal_matrix() - _face_normals(m)).max() < 1e-9
    np.testing.assert_array_equal(m.bounding_box().min(), new.min(axis=0))
    np.testing.assert_array_equal(m.bounding_box().max(), new.max(axis=0))


def test_normals_only_off_recomputes_them_in_meshlab():
    ms = _grid_set(lift=0.0)
    before = ms.current_mesh().vertex_matrix().copy()
    d = md.Deformer.from_spec(SPEC)
    m = deform_meshset(ms, d, normals=False)
    np.testing.assert_array_equal(m.vertex_matrix(), d(before))
    ref = pymeshlab.MeshSet()  # MeshLab's own (angle-weighted) normals of the deformed mesh
    ref.add_mesh(pymeshlab.Mesh(d(before), m.face_matrix()))
    ref.compute_normal_per_vertex(weightmode="By Angle")
    got = m.vertex_normal_matrix()
    got = got / np.linalg.norm(got, axis=1, keepdims=True)
    assert np.abs(got - ref.current_mesh().vertex_normal_matrix()).max() < 1e-12


_FINITE = st.floats(min_value=-1e300, max_value=1e300, allow_nan=False, allow_infinity=False, width=64)


@given(
    arrays(np.float64, st.integers(1, 40), elements=_FINITE),
    arrays(np.float64, st.integers(1, 40), elements=_FINITE),
)
@settings(max_examples=300, deadline=None)
def test_morphing_lands_on_the_target_in_at_most_two_passes(p, q):
    n = min(len(p), len(q))
    p, q = p[:n], q[:n]
    k = adapter._morphs_needed(p, q)
    assert k in (1, 2)
    r = p.copy()
    for _ in range(k):
        r = r + (q - r) * 1.0  # Vertex Linear Morphing at 100 %
    np.testing.assert_array_equal(r, q)
    assert (k == 1) == np.array_equal(p + (q - p), q)


def test_replays_run_block_by_block(monkeypatch):
    """The replay of the morphing and the unit normals go a block of rows at a time: a block that
    misses (here the last, short one) decides, and the result is that of the whole array."""
    monkeypatch.setattr(adapter, "_BLOCK", 7)
    rng = np.random.default_rng(11)
    p = rng.normal(size=(40, 3))
    q = p + 2.0 ** -rng.integers(1, 8, size=(40, 3))  # within a factor 2 of p or far: one pass each
    q = np.where(adapter._morph_once(p, q) == q, q, p)  # keep only coordinates one pass lands on
    assert adapter._lands(p, q) and adapter._morphs_needed(p, q) == 1
    q[38, 1] = -p[38, 1] * 0.3  # across 0: the first pass rounds
    assert not adapter._lands(p, q) and adapter._morphs_needed(p, q) == 2

    n = rng.normal(size=(40, 3)) * 10.0 ** rng.integers(-3, 4, size=(40, 1))
    n[3], n[20], n[33] = 0.0, [1e-170, 0.0, 0.0], np.nan  # kept: zero, underflowing, NaN
    ref = n.copy()
    length = np.sqrt(np.einsum("ij,ij->i", ref, ref))[:, None]
    np.divide(ref, length, out=ref, where=length > 0)  # the whole array at once, masked
    got = n.copy()
    adapter._unit(got)
    np.testing.assert_array_equal(got.view(np.int64), ref.view(np.int64))
    np.testing.assert_array_equal(got[[3, 20]], n[[3, 20]])


def test_comparisons_tell_signed_zeros_apart():
    a = np.array([[0.0, 1.0, np.nan]])
    b = np.array([[-0.0, 1.0, -np.nan]])
    assert adapter._equal(a, b) and not adapter._same(a, b)
    assert adapter._same(a, np.array([[0.0, 1.0, -np.nan]]))  # any NaN matches any NaN
    np.testing.assert_array_equal(adapter._differing(np.vstack([a, a]), np.vstack([a, b])), [False, True])
    assert adapter._morphs_needed(np.array([1.0, -2.0]), np.array([-0.0, 0.0])) == 1  # in value


@pytest.mark.parametrize("faces", [True, False])
@pytest.mark.parametrize("normals", [True, False])
@pytest.mark.parametrize("selected_only", [False, True])
def test_signed_zeros_are_kept_bit_for_bit(faces, normals, selected_only):
    """-0.0 coordinates where the deformer leaves them (MeshLab's morphing would write 0.0): the
    positions, and the normals written, are the deformer's bit for bit."""
    V = np.array([[-0.0, 5.0, 5.0], [1.0, 5.0, -0.0], [0.0, 6.0, 5.0], [0.2, 0.1, 0.0], [0.3, 0.0, 0.1]])
    F = np.array([[0, 1, 2], [1, 3, 2], [3, 4, 2]], dtype=np.int32)
    N = np.array([[0.0, -0.0, 1.0]] * 5)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F) if faces else pymeshlab.Mesh(V, v_normals_matrix=N))
    if selected_only:
        ms.compute_selection_by_condition_per_vertex(condselect="vi != 1")
    m = ms.current_mesh()
    v, n, chosen = m.vertex_matrix().copy(), m.vertex_normal_matrix().copy(), m.vertex_selection_array().copy()
    chosen = chosen if selected_only else np.ones(len(v), bool)
    spec = {"constraints": [{"kind": "point", "center": [0.2, 0.1, 0.0], "radius": 0.5, "offset": [0.1, 0.0, 0.0]}]}
    d = md.Deformer.from_spec(spec)
    expected, carried = v.copy(), n.copy()
    if normals:  # the others keep their normals
        expected[chosen], unit = d.deform_with_normals(v[chosen], n[chosen])
        adapter._unit(unit)
        carried[chosen] = unit
    else:
        expected[chosen] = d(v[chosen])
    assert np.signbit(expected[expected == 0]).sum() == 2 and np.abs(expected - v).max() > 0.05
    m = deform_meshset(ms, d, normals=normals, selected_only=selected_only)
    np.testing.assert_array_equal(m.vertex_matrix().view(np.int64), expected.view(np.int64))
    if normals:
        np.testing.assert_array_equal(m.vertex_normal_matrix().view(np.int64), carried.view(np.int64))
    np.testing.assert_array_equal(m.vertex_selection_array(), chosen if selected_only else False)
    np.testing.assert_array_equal(m.bounding_box().min(), expected.min(axis=0))
    assert ms.mesh_number() == 1


def test_search_radius_is_narrow_and_has_a_fallback():
    ms = _grid_set(side=10, lift=1000.0)
    box = ms.current_mesh().bounding_box()
    radius = adapter._search_radius(ms.current_mesh())
    # far above a rounding of the coordinates (about 1000), far below the spacing of the vertices
    assert 1e6 * np.spacing(1000.0) < radius < 1e-3 * float(box.diagonal()) / 10
    cloud = pymeshlab.Mesh(np.zeros((3, 3)))  # a box of one point: no extent
    cloud.update_bounding_box()
    assert adapter._search_radius(cloud) == 1.0


def test_morphing_of_infinite_coordinates_has_no_answer():
    p = np.array([[np.inf, 0.0, 1.0]])
    assert adapter._morphs_needed(p, p) == 0


def test_coincident_vertices_with_different_normals(cow_set, monkeypatch):
    """The cow has two vertices at one position with different normals: they are set by index."""
    ms = cow_set
    _decorate(ms, np.random.default_rng(3))
    m = ms.current_mesh()
    v, n0 = m.vertex_matrix().copy(), m.vertex_normal_matrix().copy()
    _, inverse, counts = np.unique(v, axis=0, return_inverse=True, return_counts=True)
    twins = np.flatnonzero(counts[inverse.ravel()] > 1)
    assert len(twins) == 2 and not np.array_equal(n0[twins[0]], n0[twins[1]])
    keep = _snapshot(m)
    calls = []
    fix = adapter._fix_normals
    monkeypatch.setattr(adapter, "_fix_normals", lambda *a: (calls.append(np.flatnonzero(a[3])), fix(*a))[1])
    d = md.Deformer.from_spec(SPEC)
    deform_meshset(ms, d)
    m = ms.current_mesh()
    assert len(calls) == 1 and set(calls[0]) <= set(twins)
    np.testing.assert_array_equal(m.vertex_matrix(), _moved(d, v, n0))
    assert np.abs(m.vertex_normal_matrix() - _carried(d, v, n0)).max() < 1e-9
    after = _snapshot(m)
    for key, value in keep.items():  # the selection is saved and restored around the fix
        np.testing.assert_array_equal(after[key], value, err_msg=key)
    np.testing.assert_array_equal(m.vertex_custom_scalar_attribute_array(adapter._SEL), keep["vsel"])


def test_an_expression_meshlab_refuses_falls_back_on_the_normal_function(cow_set, monkeypatch):
    ms = cow_set
    _decorate(ms, np.random.default_rng(6))
    m = ms.current_mesh()
    v, n0, keep = m.vertex_matrix().copy(), m.vertex_normal_matrix().copy(), _snapshot(m)
    original = pymeshlab.MeshSet.compute_normal_by_function_per_vertex

    def refuse_by_index(self, **kw):
        if kw.get("onselected"):
            raise pymeshlab.PyMeshLabException("Failed to apply filter (as if muparser refused a number)")
        return original(self, **kw)

    monkeypatch.setattr(pymeshlab.MeshSet, "compute_normal_by_function_per_vertex", refuse_by_index)
    d = md.Deformer.from_spec(SPEC)
    deform_meshset(ms, d)
    m = ms.current_mesh()
    np.testing.assert_array_equal(m.vertex_matrix(), _moved(d, v, n0))
    assert np.abs(m.vertex_normal_matrix() - _carried(d, v, n0)).max() < 1e-9
    np.testing.assert_array_equal(m.vertex_custom_scalar_attribute_array("md_ny"), m.vertex_normal_matrix()[:, 1])
    after = _snapshot(m)
    for key, value in keep.items():
        np.testing.assert_array_equal(after[key], value, err_msg=key)


def test_many_coincident_vertices_go_through_the_normal_function(monkeypatch):
    """A triangle soup (every corner its own vertex, with its face's normal): all normals differ
    at shared positions; past ``_MAX_FIX`` of them they all go through the normal function."""
    grid = _grid_set(side=12)
    V, F = grid.current_mesh().vertex_matrix(), grid.current_mesh().face_matrix()
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V[F].reshape(-1, 3), np.arange(3 * len(F), dtype=np.int32).reshape(-1, 3)))
    ms.compute_selection_by_condition_per_vertex(condselect="x > 0.3")
    m = ms.current_mesh()
    v, n0, sel = m.vertex_matrix().copy(), m.vertex_normal_matrix().copy(), m.vertex_selection_array().copy()
    monkeypatch.setattr(adapter, "_MAX_FIX", 10)
    d = md.Deformer.from_spec(SPEC | {"constraints": [{**SPEC["constraints"][0], "radius": 0.9}]})
    deform_meshset(ms, d)
    m = ms.current_mesh()
    np.testing.assert_array_equal(m.vertex_matrix(), _moved(d, v, n0))
    assert np.abs(m.vertex_normal_matrix() - _carried(d, v, n0)).max() < 1e-9
    np.testing.assert_array_equal(m.vertex_selection_array(), sel)
    np.testing.assert_array_equal(m.vertex_custom_scalar_attribute_array("md_nx"), m.vertex_normal_matrix()[:, 0])
    assert ms.mesh_number() == 1


@pytest.mark.parametrize("normals", [True, False])
def test_point_cloud_moves_exactly_and_keeps_its_colors(chameleon_set, normals):
    """No faces, so no morphing: positions through the normals, the geometric function, by index."""
    ms = chameleon_set
    ms.compute_selection_by_condition_per_vertex(condselect="z > 10")
    m = ms.current_mesh()
    v, n0 = m.vertex_matrix().copy(), m.vertex_normal_matrix().copy()
    colors, sel = m.vertex_color_matrix().copy(), m.vertex_selection_array().copy()
    spec = {"constraints": [{"kind": "point", "center": [0.0, 0.0, 0.0], "radius": 30.0, "offset": [5.0, -3.0, 8.0]}]}
    d = md.Deformer.from_spec(spec)
    deform_meshset(ms, d, normals=normals)
    m = ms.current_mesh()
    expected = _moved(d, v, n0) if normals else d(v)
    assert np.abs(expected - v).max() > 1.0
    np.testing.assert_array_equal(m.vertex_matrix(), expected)
    np.testing.assert_array_equal(m.vertex_color_matrix(), colors)
    np.testing.assert_array_equal(m.vertex_selection_array(), sel)
    if normals:
        assert np.abs(m.vertex_normal_matrix() - _carried(d, v, n0)).max() < 1e-9
    else:  # a cloud has no faces to recompute normals from: they are kept
        np.testing.assert_array_equal(m.vertex_normal_matrix(), n0)
    np.testing.assert_array_equal(m.vertex_custom_scalar_attribute_array("md_px"), expected[:, 0])
    box = m.bounding_box()
    np.testing.assert_array_equal(box.min(), expected.min(axis=0))
    assert ms.mesh_number() == 1


def test_point_cloud_with_coincident_points_moved_apart_by_a_selection():
    """Two points at one position, one selected: the transfer cannot tell them apart; by index."""
    rng = np.random.default_rng(7)
    pts = rng.uniform(-1.0, 1.0, (300, 3))
    pts[1] = pts[0] = [0.1, 0.0, 0.05]
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(pts))
    ms.compute_selection_by_condition_per_vertex(condselect="vi != 1 && x < 0.5")
    m = ms.current_mesh()
    v, chosen = m.vertex_matrix().copy(), m.vertex_selection_array().copy()
    assert chosen[0] and not chosen[1]
    d = md.Deformer.from_spec(SPEC | {"constraints": [{**SPEC["constraints"][2], "center": [0.1, 0.0, 0.0]}]})
    deform_meshset(ms, d, normals=False, selected_only=True)
    m = ms.current_mesh()
    expected = v.copy()
    expected[chosen] = d(v[chosen])
    assert not np.array_equal(expected[0], expected[1])
    np.testing.assert_array_equal(m.vertex_matrix(), expected)
    np.testing.assert_array_equal(m.vertex_selection_array(), chosen)


def test_textured_mesh_keeps_its_texture_coordinates(textured_bunny_set):
    ms = textured_bunny_set
    m = ms.current_mesh()
    v, wedges, faces = m.vertex_matrix().copy(), m.wedge_tex_coord_matrix().copy(), m.face_matrix().copy()
    n0 = m.vertex_normal_matrix().copy()
    spec = {"constraints": [{"kind": "point", "center": [0.0, 12.0, 0.0], "radius": 6.0, "offset": [0.0, 1.5, 0.5]}]}
    d = md.Deformer.from_spec(spec)
    deform_meshset(ms, d)
    m = ms.current_mesh()
    np.testing.assert_array_equal(m.vertex_matrix(), _moved(d, v, n0))
    np.testing.assert_array_equal(m.wedge_tex_coord_matrix(), wedges)
    np.testing.assert_array_equal(m.face_matrix(), faces)
    assert list(m.textures()) == ["TextureDouble_A.png"]


def test_adapter_between_filters_and_with_spec(cow_set, tmp_path):
    ms = cow_set
    ms.meshing_surface_subdivision_midpoint(iterations=1)
    before = ms.current_mesh().vertex_matrix().copy()
    deform_meshset(ms, SPEC, normals=False)  # a spec dict is accepted too
    np.testing.assert_array_equal(ms.current_mesh().vertex_matrix(), md.Deformer.from_spec(SPEC)(before))
    ms.apply_coord_laplacian_smoothing(stepsmoothnum=1)  # MeshLab filters keep working afterwards
    ms.save_current_mesh(str(tmp_path / "out.ply"))
    assert (tmp_path / "out.ply").stat().st_size > 0


def test_adapter_agrees_with_mlx_route(cow_set, tmp_path):
    from metadeform.mlx import write_mlx

    ms = cow_set
    before = ms.current_mesh().vertex_matrix().copy()
    ms2 = pymeshlab.MeshSet()
    ms2.add_mesh(pymeshlab.Mesh(before, ms.current_mesh().face_matrix()))
    deform_meshset(ms, SPEC)
    script = write_mlx(SPEC, tmp_path / "s.mlx")
    ms2.load_filter_script(str(script))
    ms2.apply_filter_script()
    assert np.abs(ms.current_mesh().vertex_matrix() - ms2.current_mesh().vertex_matrix()).max() < 1e-9


def test_adapter_mesh_id_and_errors(cow_set):
    ms = cow_set
    ms.generate_copy_of_current_mesh()  # mesh 1 becomes current
    first = ms.mesh(0).vertex_matrix().copy()
    deform_meshset(ms, SPEC, mesh_id=0)
    assert ms.current_mesh_id() == 0
    assert np.abs(ms.mesh(0).vertex_matrix() - first).max() > 0.05
    np.testing.assert_array_equal(ms.mesh(1).vertex_matrix(), first)
    with pytest.raises(InputError, match="mesh_id"):
        deform_meshset(ms, SPEC, mesh_id=7)
    with pytest.raises(InputError, match="ms: expected a pymeshlab.MeshSet"):
        deform_meshset(ms.current_mesh(), SPEC)
    with pytest.raises(InputError, match="no mesh"):
        deform_meshset(pymeshlab.MeshSet(), SPEC)


SECOND = {
    "constraints": [
        {"kind": "point", "center": [0.0, 0.1, 0.6], "radius": 0.4, "offset": [0.0, -0.06, 0.05]},
        {
            "kind": "box",
            "center": [0.0, -0.3, -0.3],
            "half_extents": [0.2, 0.1, 0.2],
            "radius": 0.3,
            "offset": [0.04, 0, 0],
        },
    ]
}


def test_adapter_can_be_applied_again_and_again(cow_set):
    ms = cow_set
    _decorate(ms, np.random.default_rng(2))
    keep = _snapshot(ms.current_mesh())
    first, second = md.Deformer.from_spec(SPEC), md.Deformer.from_spec(SECOND)
    p0 = ms.current_mesh().vertex_matrix().copy()
    n0 = ms.current_mesh().vertex_normal_matrix().copy()
    deform_meshset(ms, first)
    deform_meshset(ms, second)  # failed with "already has a custom attribute with the name md_px"
    deform_meshset(ms, first)
    m = ms.current_mesh()
    # positions and normals of each deformation in turn, normals renormalized each time
    p, n = p0, n0
    chain = []
    for d in (first, second, first):
        chain.append(p)
        p, n = _moved(d, p, n), _carried(d, p, n)
    p1, p2, expected = chain[1], chain[2], p
    assert np.abs(p2 - p1).max() > 0.02 and np.abs(expected - p2).max() > 0.05
    np.testing.assert_array_equal(m.vertex_matrix(), expected)
    assert np.abs(m.vertex_normal_matrix() - n).max() < 1e-9
    after = _snapshot(m)
    for key, value in keep.items():
        np.testing.assert_array_equal(after[key], value, err_msg=key)
    # the one scratch attribute (the cow's two coincident vertices need it) is reused, and the
    # helper point clouds are gone
    np.testing.assert_array_equal(m.vertex_custom_scalar_attribute_array(adapter._SEL), keep["vsel"])
    with pytest.raises(pymeshlab.PyMeshLabException):
        m.vertex_custom_scalar_attribute_array("md_px")
    assert ms.mesh_number() == 1 and ms.current_mesh_id() == 0


@pytest.mark.parametrize("condition", ["z < 0", "y > 0.1"])
def test_selected_only_moves_the_selected_vertices(cow_set, condition):
    ms = cow_set
    _decorate(ms, np.random.default_rng(4))
    ms.compute_selection_by_condition_per_vertex(condselect=condition)
    m = ms.current_mesh()
    before, n_before = m.vertex_matrix().copy(), m.vertex_normal_matrix().copy()
    keep = _snapshot(m)
    chosen = keep["vsel"]
    assert chosen.any() and not chosen.all() and keep["fsel"].any()
    d = md.Deformer.from_spec(SPEC)
    deform_meshset(ms, d, selected_only=True)
    m = ms.current_mesh()
    # the others keep their positions and normals bit for bit
    np.testing.assert_array_equal(m.vertex_matrix()[~chosen], before[~chosen])
    np.testing.assert_array_equal(m.vertex_normal_matrix()[~chosen], n_before[~chosen])
    assert np.abs(d(before)[chosen] - before[chosen]).max() > 0.05
    np.testing.assert_array_equal(m.vertex_matrix()[chosen], _moved(d, before[chosen], n_before[chosen]))
    n = _carried(d, before[chosen], n_before[chosen])
    assert np.abs(m.vertex_normal_matrix()[chosen] - n).max() < 1e-9
    after = _snapshot(m)
    for key, value in keep.items():  # the selection (vertices and faces) and the rest are kept
        np.testing.assert_array_equal(after[key], value, err_msg=key)


def test_selected_only_agrees_with_the_selected_only_script(cow_set, tmp_path):
    from metadeform.mlx import write_mlx

    ms = cow_set
    ms.compute_selection_by_condition_per_vertex(condselect="y > 0.1")
    ms2 = pymeshlab.MeshSet()
    ms2.add_mesh(ms.current_mesh())
    deform_meshset(ms, SPEC, selected_only=True)
    ms2.load_filter_script(str(write_mlx(SPEC, tmp_path / "s.mlx", selected_only=True)))
    ms2.apply_filter_script()
    assert np.abs(ms.current_mesh().vertex_matrix() - ms2.current_mesh().vertex_matrix()).max() < 1e-9


def test_selected_only_falls_back_on_the_selected_faces_then_refuses(cow_set, tmp_path):
    from metadeform.mlx import write_mlx

    ms = cow_set
    m = ms.current_mesh()
    with pytest.raises(InputError, match="selected_only: the mesh has no selection"):
        selected_vertices(m)
    before = m.vertex_matrix().copy()
    with pytest.raises(InputError, match="selected_only: the mesh has no selection"):
        deform_meshset(ms, SPEC, selected_only=True)
    np.testing.assert_array_equal(ms.current_mesh().vertex_matrix(), before)  # nothing was done
    ms.compute_selection_by_condition_per_face(condselect="x0 < 0")
    m = ms.current_mesh()
    faces = m.face_selection_array()
    assert faces.any() and not m.vertex_selection_array().any()
    expected = np.zeros(m.vertex_number(), bool)
    expected[m.face_matrix()[faces].ravel()] = True
    np.testing.assert_array_equal(selected_vertices(m), expected)
    before, n_before = m.vertex_matrix().copy(), m.vertex_normal_matrix()[expected]
    ms2 = pymeshlab.MeshSet()  # MeshLab's own conditional form: the .mlx script with only on selection
    ms2.add_mesh(ms.current_mesh())
    deform_meshset(ms, SPEC, selected_only=True)
    after = ms.current_mesh().vertex_matrix()
    np.testing.assert_array_equal(after[~expected], before[~expected])
    np.testing.assert_array_equal(after[expected], _moved(md.Deformer.from_spec(SPEC), before[expected], n_before))
    assert not ms.current_mesh().vertex_selection_array().any()  # the selection is left as it was
    np.testing.assert_array_equal(ms.current_mesh().face_selection_array(), faces)
    ms2.load_filter_script(str(write_mlx(SPEC, tmp_path / "s.mlx", selected_only=True)))
    ms2.apply_filter_script()
    script = ms2.current_mesh().vertex_matrix()
    np.testing.assert_array_equal(script[~expected], before[~expected])
    assert np.abs(script - after).max() < 1e-9
    # MeshLab's filter selects the vertices of the selected faces on the way; the adapter does not
    np.testing.assert_array_equal(ms2.current_mesh().vertex_selection_array(), expected)


def test_bench_rows_small():
    rows = bench_rows(n_vertices=10_000, repeat=1)
    assert [r["method"] for r in rows] == [
        "Deformer.deform_with_normals (arrays)",
        "deform_meshset (adapter)",
        "deform_meshset, GLIBC_TUNABLES=glibc.malloc.hugetlb=1 (its own process)",
        "Deformer(points) (array)",
        "deform_meshset(normals=False)",
        ".mlx filter script",
    ]
    for r in rows:
        assert r["n_points"] == 10_000 and r["n_constraints"] == 8 and r["seconds"] > 0 and r["output"]
    by = {r["method"]: r for r in rows}
    # the adapter writes exactly the deformer's positions (deform_with_normals', with normals: within
    # an ulp of __call__'s); the script agrees to muparser's rounding
    assert by["deform_meshset (adapter)"]["max_abs_diff"] <= 4e-16
    assert by["deform_meshset(normals=False)"]["max_abs_diff"] == 0.0
    assert by["deform_meshset (adapter)"]["normals_max_diff"] < 1e-12
    # the adapter in a process of its own (glibc's huge pages): the same differences from the deformer's
    huge = by["deform_meshset, GLIBC_TUNABLES=glibc.malloc.hugetlb=1 (its own process)"]
    for key in ("max_abs_diff", "normals_max_diff", "output"):
        assert huge[key] == by["deform_meshset (adapter)"][key]
    assert by[".mlx filter script"]["max_abs_diff"] < 1e-12 and by[".mlx filter script"]["normals_max_diff"] is None
    assert by["Deformer(points) (array)"]["x bare"] == 1.0 and by[".mlx filter script"]["n_filters"] > 8


def test_core_shim_reexports_and_reports_missing_plugin(monkeypatch):
    import metadeform.meshlab as shim

    assert shim.deform_meshset is deform_meshset and shim.bench_rows is bench_rows
    monkeypatch.setitem(sys.modules, "metadeform_meshlab", None)  # as if not installed
    monkeypatch.delitem(sys.modules, "metadeform.meshlab")
    with pytest.raises(MissingDependencyError, match=r"pip install \./plugins/meshlab"):
        importlib.import_module("metadeform.meshlab")
    monkeypatch.delitem(sys.modules, "metadeform.meshlab", raising=False)


def test_bench_child_answers_each_command_and_names_what_went_wrong(tmp_path):
    from metadeform_meshlab.bench import _Child

    child = _Child(3, {})
    try:
        child.prepare()
        child.run()
        with pytest.raises(RuntimeError, match="answered unknown command 'bogus'"):
            child.ask("bogus")
        # a child that fails ends; the error says so, with the last line of its stderr
        with pytest.raises(RuntimeError, match=r"answered nothing \(it ended\).*No such file"):
            child.ask(f"save {tmp_path / 'missing' / 'x.npz'}")
    finally:
        child.close()
    assert child.proc.returncode not in (None, 0)


@pytest.mark.parametrize("selected_only", [False, True])
def test_a_spec_base_moves_the_mesh_as_the_deformer_does(cow_set, selected_only):
    """A spec's global base (B(P) + the constraints' terms): positions and carried normals as
    :meth:`metadeform.Deformer.deform_with_normals` gives them; unselected vertices stay put."""
    ms = cow_set
    m = ms.current_mesh()
    V, N = m.vertex_matrix().copy(), m.vertex_normal_matrix().copy()
    if selected_only:
        ms.compute_selection_by_condition_per_vertex(condselect="(z > 0)")
    spec = dict(SPEC, base={"rotate": {"axis": [0, 1, 0], "degrees": 30}, "translate": [0.5, 0, -0.25]})
    d = md.Deformer.from_spec(spec)
    out = deform_meshset(ms, spec, selected_only=selected_only)
    chosen = V[:, 2] > 0 if selected_only else np.ones(len(V), bool)
    moved, carried = d.deform_with_normals(V[chosen], N[chosen])
    np.testing.assert_array_equal(out.vertex_matrix()[chosen], moved)
    np.testing.assert_array_equal(out.vertex_matrix()[~chosen], V[~chosen])
    carried /= np.linalg.norm(carried, axis=1, keepdims=True)
    np.testing.assert_allclose(out.vertex_normal_matrix()[chosen], carried, atol=1e-6)
