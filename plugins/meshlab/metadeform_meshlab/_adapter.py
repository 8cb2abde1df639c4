"""Deform the current mesh of a pymeshlab MeshSet, in place, keeping everything else."""

from __future__ import annotations

from typing import Any

import numpy as np

from metadeform import as_deformer
from metadeform.errors import InputError, require

__all__ = ["deform_meshset", "selected_vertices"]

#: Custom per-vertex attributes of the rare exact fallbacks (see ``_fix_normals``): the new normals
#: and the saved vertex selection. Overwritten (not added) by every call that needs them, so the
#: adapter can be applied any number of times; the fast route adds no attribute.
_NRM = ("md_nx", "md_ny", "md_nz")
_SEL = "md_sel"
#: Custom per-vertex attributes carrying the new positions of a point cloud (see ``_place_cloud``).
_POS = ("md_px", "md_py", "md_pz")

#: Vertices whose normal the fast route could not set (coincident vertices that need different
#: normals) are fixed by index, up to this many per filter; more than ``_MAX_FIX`` of them, and the
#: normals of every vertex go through MeshLab's normal function instead.
_FIX_CHUNK = 48
_MAX_FIX = 4096

#: Rows per block of the adapter's own passes over the arrays (unit normals, morphing replays):
#: 32768 rows of 3 doubles, whose temporaries stay in the cache.
_BLOCK = 1 << 15


def _pymeshlab():
    return require("pymeshlab", "metadeform_meshlab", "pip install pymeshlab")


def selected_vertices(mesh: Any) -> np.ndarray:
    """The vertices MeshLab's *only on selection* moves, as a boolean mask.

    The selected vertices; if none is selected, the vertices of the selected faces; if nothing is
    selected at all, an error (MeshLab: "Cannot apply only on selection: there is no selection").

    Parameters
    ----------
    mesh : pymeshlab.Mesh
        A compact mesh.

    Returns
    -------
    numpy.ndarray of bool, shape (n_vertices,)

    Raises
    ------
    InputError
        If neither a vertex nor a face is selected.
    """
    n = mesh.vertex_number()
    mask = np.asarray(mesh.vertex_selection_array(), dtype=bool).reshape(n)
    if mask.any():
        return mask
    faces = np.asarray(mesh.face_selection_array(), dtype=bool)
    if mesh.face_number() and faces.any():
        mask = np.zeros(n, dtype=bool)
        mask[np.asarray(mesh.face_matrix())[faces].ravel()] = True
        return mask
    raise InputError("selected_only: the mesh has no selection (select vertices or faces first)")


def _add_cloud(ms: Any, points: np.ndarray, normals: np.ndarray | None = None) -> int:
    """Add a helper point cloud (vertices ``points``, vertex normals ``normals``) to the MeshSet;
    return its id."""
    pymeshlab = _pymeshlab()
    # pybind11 converts to Eigen's layout itself: a contiguous copy first would only copy twice
    extra = {} if normals is None else {"v_normals_matrix": np.asarray(normals, dtype=np.float64)}
    ms.add_mesh(pymeshlab.Mesh(np.asarray(points, dtype=np.float64), **extra), "md_carrier", set_as_current=True)
    return int(ms.current_mesh_id())


def _morph_once(current: np.ndarray, new: np.ndarray) -> np.ndarray:
    """What one *Vertex Linear Morphing* pass at 100 % towards ``new`` computes from ``current``:
    ``p + (q - p) * 1`` per coordinate in double precision (``* 1`` and the order of the sum change
    no bit, so neither is replayed)."""
    with np.errstate(invalid="ignore", over="ignore"):
        step = np.subtract(new, current)
        step += current
    return step


def _lands(current: np.ndarray, new: np.ndarray, bits: bool = True) -> bool:
    """Whether one *Vertex Linear Morphing* pass takes ``current`` onto ``new``: bit for bit
    (:func:`_same`), or with ``bits=False`` in value (:func:`_equal`). Replayed a block of rows at
    a time: the temporaries stay in the cache, and the first block that misses ends it."""
    same = _same if bits else _equal
    for lo in range(0, len(new), _BLOCK):
        q = new[lo : lo + _BLOCK]
        if not same(_morph_once(current[lo : lo + _BLOCK], q), q):
            return False
    return True


def _morphs_needed(current: np.ndarray, new: np.ndarray) -> int:
    """How many *Vertex Linear Morphing* passes towards ``new`` bring ``current`` onto it exactly.

    This replays the filter's arithmetic (:func:`_morph_once`). One pass gives ``q`` wherever the
    difference and the sum round back to it (most moves); where not (a coordinate moving towards
    0, or across it) the result lies within a rounding of ``q``, so the second difference is exact
    and the second pass lands on it. 0 if that fails too (non-finite values: inf + (inf - inf) is
    NaN, which no further pass leaves), so no third pass is worth replaying. Exactly in value: no
    pass yields -0.0 (x + y is -0.0 only if both are), so the sign of a zero is not asked for.
    """
    if _lands(current, new, bits=False):
        return 1
    return 2 if _lands(_morph_once(current, new), new, bits=False) else 0


def _place(ms: Any, mesh_id: int, current: np.ndarray, new: np.ndarray, helper: int) -> None:
    """Set the vertex positions of mesh ``mesh_id`` (now ``current``) to ``new``, the vertices of
    the helper cloud ``helper``, exactly.

    *Vertex Linear Morphing* (``compute_coord_linear_morphing`` at 100 %) as often as
    :func:`_morphs_needed` says; in the case it has no answer for, first towards an all-zero cloud
    (``p + (0 - p) = 0`` exactly) and then towards ``helper`` (``0 + q = q``). The filter
    recomputes the face and vertex normals and the bounding box and keeps everything else. The
    morphing cannot write -0.0, so where ``new`` holds one (a vertex that stays at -0.0, say), the
    positions are then copied over by *Vertex Attribute Transfer*.
    """
    ms.set_current_mesh(mesh_id)
    exact = _lands(current, new)
    passes = 1 if exact else _morphs_needed(current, new)
    if passes == 0:
        zeros = _add_cloud(ms, np.zeros_like(new))
        ms.set_current_mesh(mesh_id)
        ms.compute_coord_linear_morphing(targetmesh=zeros, percentmorph=100.0)
        ms.set_current_mesh(zeros)
        ms.delete_current_mesh()
        ms.set_current_mesh(mesh_id)
        passes = 1
    for _ in range(passes):
        ms.compute_coord_linear_morphing(targetmesh=helper, percentmorph=100.0)
    if not exact and np.signbit(new[new == 0]).any():
        _transfer(ms, helper, mesh_id, positions=True, normals=False)
        ms.mesh(mesh_id).update_bounding_box()  # the transfer recomputes the face normals, not the box


def _place_with_normals(ms: Any, mesh_id: int, current: np.ndarray, new: np.ndarray, nrm: np.ndarray, helper: int):
    """Set the positions of mesh ``mesh_id`` to ``new`` and its vertex normals to ``nrm``, the
    vertices and normals of the helper cloud ``helper``, exactly; return the vertices whose normal
    is still to be set (a boolean mask; none, but for coincident vertices that need different
    normals).

    One *Vertex Linear Morphing* pass brings every vertex onto its new position or within a
    rounding of it; *Vertex Attribute Transfer* from the helper cloud (a cloud: from its closest
    vertex, which is at the vertex's own new position) then copies the normals and, if the pass
    was not exact bit for bit (:func:`_lands`: a rounding, or a -0.0 that the morphing writes as
    0.0), the positions. What the transfer may have mixed up (vertices within a rounding of one
    another) is checked: :func:`_place` and a transfer of the normals alone put them right.
    """
    ms.set_current_mesh(mesh_id)
    ms.compute_coord_linear_morphing(targetmesh=helper, percentmorph=100.0)
    exact = _lands(current, new)
    _transfer(ms, helper, mesh_id, positions=not exact)
    m = ms.mesh(mesh_id)
    if not exact:  # the transfer recomputes the face normals, not the bounding box
        m.update_bounding_box()
    if not exact and not _same(m.vertex_matrix(), new):
        _place(ms, mesh_id, m.vertex_matrix(), new, helper)
        _transfer(ms, helper, mesh_id)
        m = ms.mesh(mesh_id)
    return _differing(m.vertex_normal_matrix(), nrm)


def _unit(n: np.ndarray) -> None:
    """Scale the rows of ``n`` to unit length in place, a block of rows at a time; zero (or
    underflowing) and NaN rows are left as they are (the masked division, a good deal slower, only
    in a block with such a row)."""
    for lo in range(0, len(n), _BLOCK):
        block = n[lo : lo + _BLOCK]
        length = np.sqrt(np.einsum("ij,ij->i", block, block))[:, None]
        positive = length > 0
        if positive.all():
            np.divide(block, length, out=block)
        else:
            np.divide(block, length, out=block, where=positive)


def _equal(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two arrays are equal in value, NaN matching NaN and 0.0 matching -0.0 (the
    NaN-aware comparison, which is many times slower, only when the plain one fails)."""
    return bool(np.array_equal(a, b)) or bool(np.array_equal(a, b, equal_nan=True))


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two float arrays are equal bit for bit, any NaN matching any NaN; unlike ``==``,
    0.0 and -0.0 differ (MeshLab's morphing turns -0.0 into 0.0). Compared as integers first,
    elementwise (:func:`_mismatch`) only when that fails."""
    if a.shape != b.shape:
        return False
    bits = np.dtype(f"u{a.itemsize}")
    if a.dtype == b.dtype and np.array_equal(a.view(bits), b.view(bits)):
        return True
    return not _mismatch(a, b).any()


def _mismatch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Where ``a`` and ``b`` differ in value or in the sign of a zero, NaN matching NaN."""
    with np.errstate(invalid="ignore"):
        differ = (a != b) | (np.signbit(a) != np.signbit(b))
    differ &= ~(np.isnan(a) & np.isnan(b))
    return differ


def _differing(got: np.ndarray, want: np.ndarray) -> np.ndarray:
    """The rows of ``got`` that are not ``want`` bit for bit (:func:`_same`), as a mask."""
    if _same(got, want):
        return np.zeros(len(want), dtype=bool)
    return np.asarray(_mismatch(got, want).any(axis=1))


def _transfer(ms: Any, helper: int, mesh_id: int, positions: bool = False, normals: bool = True) -> None:
    """*Vertex Attribute Transfer* of the normals and/or the positions from the helper cloud
    ``helper`` to mesh ``mesh_id`` (each vertex takes them from the helper vertex closest to it);
    ``mesh_id`` is the current mesh afterwards.

    The filter names both meshes, so it runs with the helper as the current mesh: after every
    filter pymeshlab counts the current mesh's selected vertices and faces, and the helper has no
    faces to count (the mesh's own counts stay right: the transfer selects nothing).
    """
    pymeshlab = _pymeshlab()
    radius = pymeshlab.PureValue(_search_radius(ms.mesh(mesh_id)))
    ms.set_current_mesh(helper)
    try:
        ms.transfer_attributes_per_vertex(
            sourcemesh=helper,
            targetmesh=mesh_id,
            geomtransfer=positions,
            normaltransfer=normals,
            colortransfer=False,
            upperbound=radius,
        )
    finally:
        ms.set_current_mesh(mesh_id)


def _place_cloud(ms: Any, mesh_id: int, current: np.ndarray, new: np.ndarray) -> None:
    """Set the positions of the point cloud ``mesh_id`` (now ``current``) to ``new``, exactly.

    MeshLab's morphing needs faces, so a cloud's new positions go in as its normals (*Vertex
    Attribute Transfer* from a helper cloud at the current positions, whose normals are the new
    positions), are copied to the custom attributes ``md_px, md_py, md_pz`` and set by the *Per
    Vertex Geometric Function* (``x = md_px``, ...: exact copies; the function also recomputes the
    bounding box). Coincident points that move apart (a partial selection among them) are then set
    by index. The normals are set afterwards by the caller.
    """
    helper = _add_cloud(ms, current, new)
    try:
        _transfer(ms, helper, mesh_id)
        for axis, name in zip("xyz", _POS):
            ms.compute_new_custom_scalar_attribute_per_vertex(name=name, expr=f"n{axis}")
        ms.compute_coord_by_function(x=_POS[0], y=_POS[1], z=_POS[2], onselected=False)
    finally:
        ms.set_current_mesh(helper)
        ms.delete_current_mesh()
        ms.set_current_mesh(mesh_id)
    wrong = _differing(ms.current_mesh().vertex_matrix(), new)
    if wrong.any() and not _set_by_index(ms, mesh_id, new, wrong, "positions"):
        raise InputError("ms: the point cloud's new positions could not be set exactly (non-finite values)")


def _search_radius(mesh: Any) -> float:
    """How far *Vertex Attribute Transfer* looks for a helper vertex (world units): a billionth of
    the bounding box's extent (diagonal plus largest coordinate). Every vertex has one at distance
    0 or within a rounding of its coordinates (some 1e-16 of them), and the narrower the search, the
    fewer neighbours each lookup weighs (at 1e-3 of the diagonal the transfer of 1M vertices took
    some 10 % longer). MeshLab reads the radius as a float32, hence the upper limit."""
    box = mesh.bounding_box()
    extent = float(box.diagonal()) + float(np.abs(np.concatenate([box.min(), box.max()])).max())
    radius = extent * 1e-9
    return radius if 0.0 < radius < 1e30 else 1.0


def _set_by_index(ms: Any, mesh_id: int, values: np.ndarray, wrong: np.ndarray, what: str) -> bool:
    """Set the normals (``what="normals"``) or the positions (``"positions"``) of the ``wrong``
    vertices of mesh ``mesh_id`` to ``values``; return whether every vertex now holds its value.

    MeshLab's *Per Vertex Normal Function* (or *Geometric Function*) only on a selection of them,
    chosen by index (``vi``), a few at a time, with their values written out (``repr`` of a double
    reads back as the same double); the selection is saved in the custom attribute ``md_sel``
    (``vsel``) and restored from it. Values muparser cannot read (non-finite, subnormal) are not
    tried. The geometric function recomputes the normals.
    """
    pymeshlab = _pymeshlab()
    ms.set_current_mesh(mesh_id)
    index = np.flatnonzero(wrong)
    chosen = values[index]
    if not (np.isfinite(chosen).all() and ((chosen == 0) | (np.abs(chosen) > 1e-300)).all()):
        return False
    if what == "normals":
        setter, names = ms.compute_normal_by_function_per_vertex, ("nx", "ny", "nz")
    else:
        setter, names = ms.compute_coord_by_function, ("x", "y", "z")
    ms.compute_new_custom_scalar_attribute_per_vertex(name=_SEL, expr="vsel")
    try:
        for lo in range(0, len(index), _FIX_CHUNK):
            chunk = index[lo : lo + _FIX_CHUNK]
            ms.compute_selection_by_condition_per_vertex(condselect="||".join(f"vi=={i}" for i in chunk))
            exprs = []
            for axis, default in enumerate(names):
                expr = default
                for i in chunk[::-1]:
                    expr = f"(vi=={i}?{float(values[i, axis])!r}:{expr})"
                exprs.append(expr)
            setter(x=exprs[0], y=exprs[1], z=exprs[2], onselected=True)
    except pymeshlab.PyMeshLabException:  # an expression muparser would not take
        pass
    ms.compute_selection_by_condition_per_vertex(condselect=f"{_SEL}>0.5")
    m = ms.current_mesh()
    got = m.vertex_normal_matrix() if what == "normals" else m.vertex_matrix()
    return not _differing(got, values).any()


def _fix_normals(ms: Any, mesh_id: int, nrm: np.ndarray, wrong: np.ndarray) -> None:
    """Set the vertex normals of the ``wrong`` vertices of mesh ``mesh_id`` to ``nrm``, exactly.

    A few vertices (or any number in a point cloud): by index (:func:`_set_by_index`). Many (or
    values a script cannot spell), in a mesh: the normals go in as positions (exactly, see
    :func:`_place`), are copied to the custom attributes ``md_nx, md_ny, md_nz``, the positions are
    put back, and the normal function copies the attributes to every vertex.
    """
    m = ms.mesh(mesh_id)
    cloud = m.face_number() == 0
    if (cloud or wrong.sum() <= _MAX_FIX) and _set_by_index(ms, mesh_id, nrm, wrong, "normals"):
        return
    if cloud:
        raise InputError("ms: the point cloud's new normals could not be set exactly (non-finite values)")
    positions = m.vertex_matrix()
    helpers = [_add_cloud(ms, nrm), _add_cloud(ms, positions)]
    try:
        _place(ms, mesh_id, positions, nrm, helpers[0])  # the normals, as positions for a moment
        for axis, name in zip("xyz", _NRM):
            ms.compute_new_custom_scalar_attribute_per_vertex(name=name, expr=axis)
        _place(ms, mesh_id, nrm, positions, helpers[1])
        ms.compute_normal_by_function_per_vertex(x=_NRM[0], y=_NRM[1], z=_NRM[2], onselected=False)
    finally:
        for helper in helpers:
            ms.set_current_mesh(helper)
            ms.delete_current_mesh()
        ms.set_current_mesh(mesh_id)


def _set_normals(ms: Any, mesh_id: int, positions: np.ndarray, nrm: Any) -> None:
    """Set the vertex normals of mesh ``mesh_id`` (at ``positions`` already) to ``nrm``, exactly:
    *Vertex Attribute Transfer* from a helper cloud, then :func:`_fix_normals`."""
    helper = _add_cloud(ms, positions, nrm)
    try:
        _transfer(ms, helper, mesh_id)
    finally:
        ms.set_current_mesh(helper)
        ms.delete_current_mesh()
        ms.set_current_mesh(mesh_id)
    wrong = _differing(ms.current_mesh().vertex_normal_matrix(), nrm)
    if wrong.any():
        _fix_normals(ms, mesh_id, nrm, wrong)


def deform_meshset(
    ms: Any, deformer: Any, *, mesh_id: int | None = None, normals: bool = True, selected_only: bool = False
) -> Any:
    """Deform a mesh of a :class:`pymeshlab.MeshSet` in place.

    Only the vertex positions (and, with ``normals=True``, the vertex normals) change: faces,
    vertex and face colors, quality, selections, texture coordinates, textures, the mesh's
    transform matrix and custom attributes are kept, because the new positions are applied with
    MeshLab's own filters instead of rebuilding the mesh. This makes the call usable between
    MeshLab filters in a script, and any number of times on the same mesh.

    Parameters
    ----------
    ms : pymeshlab.MeshSet
        The mesh set; its current mesh (or ``mesh_id``) is deformed.
    deformer : Deformer, dict, str or os.PathLike
        A :class:`metadeform.Deformer`, or a spec (dict, ``.json`` or ``.toml`` path).
    mesh_id : int, optional
        Mesh to deform; it becomes the current mesh. Default: the current mesh.
    normals : bool
        If True (default) the vertex normals are carried through the deformation, ``J^-T n``
        renormalized to unit length (:meth:`metadeform.Deformer.deform_with_normals`); if False
        MeshLab's recomputed (angle-weighted) normals are kept. Face normals are always recomputed
        from the deformed geometry.
    selected_only : bool
        If True only the selected vertices move, as with MeshLab's *only on selection* and the
        ``selected_only`` scripts of :mod:`metadeform.mlx`: the selected vertices, or, when none is
        selected, the vertices of the selected faces (see :func:`selected_vertices`). The other
        vertices keep their positions and (with ``normals=True``) their normals, bit for bit. The
        selection itself is not changed.

    Returns
    -------
    pymeshlab.Mesh
        The deformed mesh.

    Raises
    ------
    InputError
        If ``ms`` is no MeshSet, holds no mesh, ``mesh_id`` does not exist, or ``selected_only``
        is set and nothing is selected.

    Notes
    -----
    The new positions and normals reach the mesh, exactly, through one helper point cloud holding
    both: *Vertex Linear Morphing* towards it moves every vertex onto its new position (or within
    a rounding of it), and *Vertex Attribute Transfer* from it copies each vertex's new normal
    (and, where the morphing rounded, its exact position) from the helper vertex at that position.
    The helper is deleted afterwards; the other meshes of the MeshSet are not touched. Vertices
    that share a position but need different normals (a seam of duplicated vertices) are set by
    MeshLab's normal function, through the custom vertex attribute ``md_sel`` (a few of them) or
    ``md_nx, md_ny, md_nz`` (many), which stay on the mesh and are overwritten by every call that
    needs them (MeshLab has no filter that removes a custom attribute, and pymeshlab adds one only
    under a new name); a custom attribute of another type under one of these names is an error of
    MeshLab's. A point cloud (no faces: MeshLab's morphing refuses it) takes its new positions
    through its normals, the attributes ``md_px, md_py, md_pz`` and the *Per Vertex Geometric
    Function* (see ``_place_cloud``), then its normals (carried, or with ``normals=False`` the ones
    it had) by the transfer.
    """
    pymeshlab = _pymeshlab()
    if not isinstance(ms, pymeshlab.MeshSet):
        raise InputError(f"ms: expected a pymeshlab.MeshSet, got {type(ms).__name__}")
    d = as_deformer(deformer)
    if mesh_id is not None:
        if not ms.mesh_id_exists(int(mesh_id)):
            raise InputError(f"mesh_id: no mesh with id {mesh_id} in the MeshSet")
        ms.set_current_mesh(int(mesh_id))
    if ms.mesh_number() == 0:
        raise InputError("ms: the MeshSet holds no mesh")
    target = ms.current_mesh_id()
    m = ms.current_mesh()
    if m.vertex_number() == 0:
        return m
    if not m.is_compact():
        m.compact()
    # row-major like the core's output, for the replays of the morphing (the core reads any order)
    points = np.ascontiguousarray(m.vertex_matrix())
    cloud = m.face_number() == 0
    old = m.vertex_normal_matrix() if normals or cloud else None
    kept = old if cloud else None  # a cloud's normals, if not carried (``old`` changes only if they are)
    mask = selected_vertices(m) if selected_only else None
    moving = points if mask is None else points[mask]
    nrm = None
    if normals:
        assert old is not None  # read above whenever normals are carried
        moved, carried = d.deform_with_normals(moving, old if mask is None else old[mask])
        _unit(carried)  # MeshLab's vertex normals are area-weighted sums; the adapter hands back unit normals
        if mask is None:
            nrm = carried
        else:  # the other vertices keep their normals
            nrm = old
            nrm[mask] = carried
    else:
        moved = d(moving)
    if mask is None:
        new = np.asarray(moved, dtype=np.float64)
    else:
        new = points.copy()
        new[mask] = moved
    # MeshLab's attribute transfer works in world coordinates (through the mesh's transform
    # matrix and back, which rounds): the matrix is set aside meanwhile and restored
    matrix = np.array(m.transform_matrix(), dtype=np.float64)
    unframed = not np.array_equal(matrix, np.eye(4))
    if unframed:
        ms.set_matrix(transformmatrix=np.eye(4), compose=False, freeze=False)
    if cloud:
        try:
            _place_cloud(ms, target, points, new)
            _set_normals(ms, target, new, kept if nrm is None else nrm)
        finally:
            ms.set_current_mesh(target)
            if unframed:
                ms.set_matrix(transformmatrix=matrix, compose=False, freeze=False)
        return ms.current_mesh()
    helper = _add_cloud(ms, new, nrm)
    try:
        if nrm is None:
            _place(ms, target, points, new, helper)
        else:
            wrong = _place_with_normals(ms, target, points, new, nrm, helper)
            if wrong.any():
                _fix_normals(ms, target, nrm, wrong)
    finally:
        ms.set_current_mesh(helper)
        ms.delete_current_mesh()
        ms.set_current_mesh(target)
        if unframed:
            ms.set_matrix(transformmatrix=matrix, compose=False, freeze=False)
    return ms.current_mesh()
