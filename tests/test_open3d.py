"""Open3D adapters (metadeform.open3d): legacy and tensor geometries keep their attributes, normals
and covariances are transported."""

from pathlib import Path

import numpy as np
import pytest

import metadeform as md

o3d = pytest.importorskip("open3d")

from metadeform.open3d import deform  # noqa: E402


def _deformer():
    return md.Deformer(
        [
            md.Point(center=[0.2, 0.1, 0.0], radius=1.2, offset=[0.15, -0.1, 0.2]),
            md.Segment(start=[-1, 0, 0.5], end=[1, 0, 0.5], radius=0.8, offset=[0, 0.12, 0]),
        ]
    )


def _sphere_points(rng, n=400):
    p = rng.normal(size=(n, 3))
    return p / np.linalg.norm(p, axis=1, keepdims=True)


@pytest.mark.seed(1)
def test_legacy_pointcloud_keeps_attributes_and_copies(rng):
    pts = rng.uniform(-1, 1, (300, 3))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pcd.colors = o3d.utility.Vector3dVector(rng.uniform(0, 1, (300, 3)))
    pcd.normals = o3d.utility.Vector3dVector(_sphere_points(rng, 300))
    a = rng.normal(size=(300, 3, 3))
    pcd.covariances = o3d.utility.Matrix3dVector(a @ a.transpose(0, 2, 1))
    before = {k: np.asarray(getattr(pcd, k)).copy() for k in ("points", "colors", "normals", "covariances")}
    d = _deformer()
    out = deform(pcd, d)
    assert out is not pcd
    for k, v in before.items():  # input untouched
        np.testing.assert_array_equal(np.asarray(getattr(pcd, k)), v)
    np.testing.assert_allclose(np.asarray(out.points), d(pts), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(out.colors), before["colors"])
    n = np.asarray(out.normals)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(n, d.transform_normals(pts, before["normals"]), atol=1e-12)
    j = d.jacobian(pts)
    np.testing.assert_allclose(
        np.asarray(out.covariances), j @ before["covariances"] @ j.transpose(0, 2, 1), atol=1e-12
    )
    assert not np.allclose(np.asarray(out.points), pts)


@pytest.mark.seed(2)
def test_legacy_in_place_returns_same_object(rng):
    pts = rng.uniform(-1, 1, (100, 3))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    d = _deformer()
    out = deform(pcd, d, in_place=True)
    assert out is pcd
    np.testing.assert_allclose(np.asarray(pcd.points), d(pts), atol=1e-12)


@pytest.mark.seed(3)
def test_legacy_mesh_keeps_attributes_and_transports_normals(rng):
    d = _deformer()
    mesh = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=12)
    mesh.compute_vertex_normals()
    nv, nt = len(mesh.vertices), len(mesh.triangles)
    mesh.vertex_colors = o3d.utility.Vector3dVector(rng.uniform(0, 1, (nv, 3)))
    mesh.triangle_uvs = o3d.utility.Vector2dVector(rng.uniform(0, 1, (3 * nt, 2)))
    mesh.triangle_material_ids = o3d.utility.IntVector(rng.integers(0, 3, nt).astype(np.int32))
    v0 = np.asarray(mesh.vertices).copy()
    tri = np.asarray(mesh.triangles).copy()
    vn0 = np.asarray(mesh.vertex_normals).copy()
    tn0 = np.asarray(mesh.triangle_normals).copy()
    out = deform(mesh, d)
    np.testing.assert_array_equal(np.asarray(mesh.vertices), v0)
    np.testing.assert_allclose(np.asarray(out.vertices), d(v0), atol=1e-12)
    np.testing.assert_array_equal(np.asarray(out.triangles), tri)
    np.testing.assert_array_equal(np.asarray(out.vertex_colors), np.asarray(mesh.vertex_colors))
    np.testing.assert_array_equal(np.asarray(out.triangle_uvs), np.asarray(mesh.triangle_uvs))
    np.testing.assert_array_equal(np.asarray(out.triangle_material_ids), np.asarray(mesh.triangle_material_ids))
    np.testing.assert_allclose(np.asarray(out.vertex_normals), d.transform_normals(v0, vn0), atol=1e-12)
    centroids = v0[tri].mean(axis=1)
    np.testing.assert_allclose(np.asarray(out.triangle_normals), d.transform_normals(centroids, tn0), atol=1e-12)
    # transported triangle normals agree with the normals of the deformed flat faces
    nv_ = np.asarray(out.vertices)[tri]
    face_n = np.cross(nv_[:, 1] - nv_[:, 0], nv_[:, 2] - nv_[:, 0])
    face_n /= np.linalg.norm(face_n, axis=1, keepdims=True)
    assert np.median(np.sum(face_n * np.asarray(out.triangle_normals), axis=1)) > 0.99


@pytest.mark.seed(4)
def test_legacy_lineset(rng):
    pts = rng.uniform(-1, 1, (20, 3))
    ls = o3d.geometry.LineSet(o3d.utility.Vector3dVector(pts), o3d.utility.Vector2iVector(np.arange(20).reshape(10, 2)))
    ls.colors = o3d.utility.Vector3dVector(rng.uniform(0, 1, (10, 3)))
    d = _deformer()
    out = deform(ls, d)
    np.testing.assert_allclose(np.asarray(out.points), d(pts), atol=1e-12)
    np.testing.assert_array_equal(np.asarray(out.lines), np.asarray(ls.lines))
    np.testing.assert_array_equal(np.asarray(out.colors), np.asarray(ls.colors))
    np.testing.assert_array_equal(np.asarray(ls.points), pts)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.seed(5)
def test_tensor_pointcloud_dtype_attributes_in_place(dtype, rng):
    pts = rng.uniform(-1, 1, (500, 3)).astype(dtype)
    nrm = _sphere_points(rng, 500).astype(dtype)
    pcd = o3d.t.geometry.PointCloud(o3d.core.Tensor.from_numpy(pts.copy()))
    pcd.point.normals = o3d.core.Tensor.from_numpy(nrm.copy())
    pcd.point.colors = o3d.core.Tensor.from_numpy(rng.uniform(0, 1, (500, 3)).astype(np.float32))
    pcd.point["intensity"] = o3d.core.Tensor.from_numpy(rng.uniform(0, 1, (500, 1)).astype(np.float32))
    pcd.point["label"] = o3d.core.Tensor.from_numpy(rng.integers(0, 9, (500, 1)).astype(np.int32))
    d = _deformer()
    out = deform(pcd, d)
    assert out is not pcd
    np.testing.assert_array_equal(pcd.point.positions.numpy(), pts)  # input untouched
    got = out.point.positions.numpy()
    assert got.dtype == dtype and out.point.normals.numpy().dtype == dtype
    np.testing.assert_array_equal(got, d(pts))
    tol = 1e-5 if dtype == np.float32 else 1e-12
    np.testing.assert_allclose(out.point.normals.numpy(), d.transform_normals(pts, nrm), atol=tol)
    for key in ("colors", "intensity", "label"):
        np.testing.assert_array_equal(out.point[key].numpy(), pcd.point[key].numpy())
        assert out.point[key].dtype == pcd.point[key].dtype
        assert not np.shares_memory(out.point[key].numpy(), pcd.point[key].numpy())  # a copy
    same = deform(pcd, d, in_place=True)
    assert same is pcd
    np.testing.assert_array_equal(pcd.point.positions.numpy(), d(pts))
    assert pcd.point.positions.dtype == out.point.positions.dtype


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.seed(6)
def test_tensor_mesh_keeps_attributes(dtype, rng):
    legacy = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=10)
    legacy.compute_vertex_normals()
    mesh = o3d.t.geometry.TriangleMesh.from_legacy(
        legacy, vertex_dtype=o3d.core.float32 if dtype == np.float32 else o3d.core.float64
    )
    nv, nt = len(legacy.vertices), len(legacy.triangles)
    mesh.vertex["weight"] = o3d.core.Tensor.from_numpy(rng.uniform(0, 1, (nv, 1)).astype(dtype))
    mesh.triangle["normals"] = o3d.core.Tensor.from_numpy(np.asarray(legacy.triangle_normals).astype(dtype))
    mesh.triangle["tag"] = o3d.core.Tensor.from_numpy(rng.integers(0, 5, (nt, 1)).astype(np.int64))
    mesh.material.set_default_properties()
    mesh.material.material_name = "defaultLit"
    mesh.material.scalar_properties["roughness"] = 0.25
    pts = mesh.vertex.positions.numpy().copy()
    d = _deformer()
    out = deform(mesh, d)
    assert out.material.material_name == "defaultLit" and out.material.scalar_properties["roughness"] == 0.25
    for a, b in ((out.vertex["weight"], mesh.vertex["weight"]), (out.triangle.indices, mesh.triangle.indices)):
        assert not np.shares_memory(a.numpy(), b.numpy())  # a copy
    assert out.vertex.positions.numpy().dtype == dtype
    assert out.vertex.normals.numpy().dtype == dtype
    assert out.triangle["normals"].numpy().dtype == dtype
    np.testing.assert_array_equal(out.vertex.positions.numpy(), d(pts))
    np.testing.assert_array_equal(out.triangle.indices.numpy(), mesh.triangle.indices.numpy())
    np.testing.assert_array_equal(out.vertex["weight"].numpy(), mesh.vertex["weight"].numpy())
    np.testing.assert_array_equal(out.triangle["tag"].numpy(), mesh.triangle["tag"].numpy())
    np.testing.assert_array_equal(mesh.vertex.positions.numpy(), pts)


@pytest.mark.seed(8)
def test_tensor_lineset_keeps_its_lines(rng):
    pts = rng.uniform(-1, 1, (20, 3)).astype(np.float32)
    ls = o3d.t.geometry.LineSet(o3d.core.Tensor(pts), o3d.core.Tensor(np.array([[i, i + 1] for i in range(19)])))
    ls.line.colors = o3d.core.Tensor(rng.uniform(0, 1, (19, 3)).astype(np.float32))
    d = _deformer()
    out = deform(ls, d)
    np.testing.assert_array_equal(out.point.positions.numpy(), d(pts))
    np.testing.assert_array_equal(out.line.indices.numpy(), ls.line.indices.numpy())
    np.testing.assert_array_equal(out.line.colors.numpy(), ls.line.colors.numpy())
    np.testing.assert_array_equal(ls.point.positions.numpy(), pts)


@pytest.mark.seed(7)
def test_deformed_sphere_normals_match_finite_differences(rng):
    """Normals of a deformed unit sphere: transported n' vs the cross product of deformed tangents."""
    p = _sphere_points(rng, 300)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    pcd.normals = o3d.utility.Vector3dVector(p.copy())  # analytic normals of the unit sphere
    d = md.Deformer(
        [
            md.Point(center=[0.6, 0.5, 0.3], radius=1.0, offset=[0.25, 0.1, -0.15]),
            md.Sphere(center=[-0.5, 0, 0], sphere_radius=0.2, radius=0.9, offset=[0, 0.2, 0.1]),
        ]
    )
    got = np.asarray(deform(pcd, d).normals)
    helper = np.where(np.abs(p[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    t1 = np.cross(p, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(p, t1)
    h = 1e-5
    dt1 = (d(p + h * t1) - d(p - h * t1)) / (2 * h)
    dt2 = (d(p + h * t2) - d(p - h * t2)) / (2 * h)
    ref = np.cross(dt1, dt2)
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    ref *= np.sign(np.sum(ref * p, axis=1, keepdims=True))  # outward, like the input
    moved = np.linalg.norm(d.displacement(p), axis=1) > 0
    assert moved.sum() > 50
    np.testing.assert_allclose(got, ref, atol=1e-6)
    np.testing.assert_allclose(got[~moved], p[~moved], atol=1e-12)


def test_unsupported_type():
    with pytest.raises(md.InputError, match="geometry: expected one of"):
        deform(np.zeros((3, 3)), _deformer())


@pytest.mark.slow
def test_deform_geometry_script_tensor_point_cloud_ply(tmp_path, rng):
    # a PLY with vertices only, read with --tensor: a point cloud (its mesh has no "indices")
    import json
    import subprocess
    import sys

    o3d = pytest.importorskip("open3d")
    pts = rng.random((200, 3))
    src = tmp_path / "cloud.ply"
    o3d.io.write_point_cloud(str(src), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)))
    spec = tmp_path / "s.json"
    spec.write_text(
        json.dumps(
            {"constraints": [{"kind": "point", "center": [0.5, 0.5, 0.5], "radius": 0.4, "offset": [0, 0, 0.05]}]}
        )
    )
    script = Path(__file__).resolve().parent.parent / "plugins" / "open3d" / "deform_geometry.py"
    res = subprocess.run(
        [sys.executable, str(script), str(spec), str(src), str(tmp_path / "out.ply"), "--tensor"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    assert "200 points deformed" in res.stdout
    out = np.asarray(o3d.io.read_point_cloud(str(tmp_path / "out.ply")).points)
    d = md.Deformer.from_spec(str(spec))
    np.testing.assert_allclose(out, d(pts), atol=1e-6)
