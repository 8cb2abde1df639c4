"""Offscreen rendering (metadeform.render): pictures that are not blank, before/after pairs."""

import numpy as np
import pytest

import metadeform as md

o3d = pytest.importorskip("open3d")
pytestmark = pytest.mark.render

POINT = {"kind": "point", "center": [0, 0, 0], "radius": 0.5, "offset": [0, 0.1, 0]}


def _render_or_skip(*args, **kwargs):
    from metadeform import render

    try:
        return render.render_geometries(*args, **kwargs)
    except md.MissingDependencyError as exc:  # no usable graphics stack on this machine
        pytest.skip(str(exc))


def test_render_not_blank(tmp_path):
    from metadeform import render
    from metadeform.viz import constraint_geometry

    mesh = o3d.geometry.TriangleMesh.create_sphere(radius=0.5, resolution=16)
    geoms = [mesh] + constraint_geometry({"constraints": [POINT]})
    cam = render.camera_for(geoms, direction=(1, 0.5, 1.5))
    img = _render_or_skip(geoms, camera=cam, width=96, height=72)
    assert img.shape == (72, 96, 3) and img.dtype == np.uint8
    nonwhite = (img < 250).any(axis=2).mean()
    assert 0.05 < nonwhite < 0.95, nonwhite
    assert img.std() > 10
    path = tmp_path / "pair.png"
    pair = render.render_before_after([mesh], geoms, path, camera=cam, width=96, height=72)
    assert pair.shape == (72, 2 * 96 + 8, 3)
    back = np.asarray(o3d.io.read_image(str(path)))
    np.testing.assert_array_equal(back, pair)
    assert [p.name for p in tmp_path.iterdir()] == ["pair.png"]  # no temporary file left


def test_numpy_rasterizer_covers_the_pixels_a_triangle_covers():
    # a triangle facing the camera, drawn without supersampling: the pixels whose centres fall in
    # the projected triangle (a plain numpy point-in-triangle test) are the drawn ones
    from metadeform import render

    cam = render.Camera(center=np.zeros(3), eye=np.array([0.0, 0.0, 5.0]), up=np.array([0.0, 1.0, 0.0]), fov=40.0)
    tri = np.array([[-1.0, -0.8, 0.0], [1.2, -0.5, 0.0], [0.1, 1.0, 0.0]])
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(tri), o3d.utility.Vector3iVector([[0, 1, 2]]))
    w, h = 64, 48
    img = render.render_geometries([mesh], camera=cam, width=w, height=h, supersample=1)
    scale = 0.5 * h / np.tan(np.radians(20.0))
    sx = 0.5 * w + scale * tri[:, 0] / 5.0
    sy = 0.5 * h - scale * tri[:, 1] / 5.0
    py, px = np.mgrid[0:h, 0:w] + 0.5

    def side(i, j):
        return (sx[j] - sx[i]) * (py - sy[i]) - (sy[j] - sy[i]) * (px - sx[i])

    s0, s1, s2 = side(0, 1), side(1, 2), side(2, 0)
    inside = ((s0 >= 0) & (s1 >= 0) & (s2 >= 0)) | ((s0 <= 0) & (s1 <= 0) & (s2 <= 0))
    drawn = (img < 250).any(axis=2)
    assert inside.sum() > 300
    assert (drawn != inside).sum() <= 0.02 * inside.sum()  # pixel centres on an edge may go either way


def test_numpy_rasterizer_keeps_the_nearest_surface():
    from metadeform import render

    cam = render.Camera(center=np.zeros(3), eye=np.array([0.0, 0.0, 5.0]), up=np.array([0.0, 1.0, 0.0]))
    near = o3d.geometry.TriangleMesh.create_box(1.0, 1.0, 0.1).translate([-0.5, -0.5, 1.0])
    far = o3d.geometry.TriangleMesh.create_box(2.0, 2.0, 0.1).translate([-1.0, -1.0, -1.0])
    near.paint_uniform_color([1.0, 0.0, 0.0])
    far.paint_uniform_color([0.0, 0.0, 1.0])
    for order in ([near, far], [far, near]):
        img = render.render_geometries(order, camera=cam, width=60, height=60).astype(int)
        centre = img[30, 30]
        assert centre[0] > 2 * centre[2]  # red (near) in front, whatever the order
        corner = img[30, 12]
        assert corner[2] > 2 * corner[0]  # blue (far) around it


def test_backends_agree_and_an_unknown_one_is_refused():
    from metadeform import render

    mesh = o3d.geometry.TriangleMesh.create_sphere(radius=0.5, resolution=16)
    cam = render.camera_for([mesh], direction=(1, 0.5, 1.5))
    a = render.render_geometries([mesh], camera=cam, width=96, height=72)
    b = _render_or_skip([mesh], camera=cam, width=96, height=72, backend="open3d")
    da, db = (a < 250).any(axis=2), (b < 250).any(axis=2)
    assert (da != db).mean() < 0.03  # the same silhouette
    with pytest.raises(md.InputError, match="backend: expected 'numpy' or 'open3d', got 'vulkan'"):
        render.render_geometries([mesh], camera=cam, width=8, height=8, backend="vulkan")
