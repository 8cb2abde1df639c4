"""The demo (paper's figure 3 on pymeshlab's cow) and the figures' animations in data/ (their specs:
test_spec.py)."""

import os
import warnings
from pathlib import Path

import numpy as np
import pytest

import metadeform as md
from metadeform import io as mdio


def _cow():
    pytest.importorskip("pymeshlab")
    from metadeform.models import cow_path

    return mdio.read(cow_path())


def test_animations_are_keyed_specs_that_never_fold(data_animation):
    # every animation of data/ is a keyed spec for the cow; no frame (16 over its keys) can fold space
    from metadeform.spec import animation_frames, keyed_values, load_spec

    doc = load_spec(data_animation)
    assert doc.get("model") == "cow" and keyed_values(doc)
    frames = animation_frames(data_animation, frames=16)
    assert len(frames) == 16 and frames[0] != frames[-1]
    with warnings.catch_warnings():
        warnings.simplefilter("error", md.FoldWarning)
        for spec in frames:
            md.Deformer.from_spec(spec)


def test_examples_ship_the_repository_specs(tmp_path):
    # the specs of data/ are the package's examples (metadeform/data), listed and copied out
    from metadeform import examples

    repo = Path(__file__).resolve().parent.parent / "data"
    assert examples.names() == sorted(p.stem for p in repo.glob("*.json"))
    for name in examples.names():
        assert Path(examples.path(name)).read_bytes() == (repo / f"{name}.json").read_bytes()
    written = examples.copy_to(tmp_path / "ex")
    assert sorted(Path(p).name for p in written) == sorted([f"{n}.json" for n in examples.names()] + ["README.md"])
    with pytest.raises(md.InputError, match="no example named 'fig99'"):
        examples.path("fig99")


def test_fig3_segment_lies_on_the_back_and_moves_only_the_upper_body():
    from metadeform import examples

    g = _cow()
    pts = g.points
    d = md.Deformer.from_spec(examples.path("fig3_cow_segment"))
    seg = d.constraints[0]
    # the segment runs along the top of the back (within 3 cm of the highest vertices there)
    for t in np.linspace(0, 1, 5):
        q = seg.start + t * (seg.end - seg.start)
        near = pts[np.abs(pts[:, 2] - q[2]) < 0.05]
        assert abs(near[:, 1].max() - q[1]) < 0.03
    disp = d.displacement(pts)
    moved = np.linalg.norm(disp, axis=1) > 1e-12
    assert 100 < moved.sum() < len(pts) // 2
    assert (disp[moved, 1] > 0).all() and np.allclose(disp[:, [0, 2]], 0)
    assert pts[moved, 1].min() > -0.2  # legs and hooves stay
    top = np.argmax(np.where(np.abs(pts[:, 2]) < 0.1, pts[:, 1], -np.inf))
    assert disp[top, 1] > 0.8 * seg.offset[1]


@pytest.mark.render
def test_run_demo_writes_mesh_spec_and_picture(tmp_path):
    o3d = pytest.importorskip("open3d")
    from metadeform.demo import run_demo

    g = _cow()
    try:
        paths = run_demo(tmp_path / "out", width=160, height=120)
    except md.MissingDependencyError as exc:
        if "OffscreenRenderer" in str(exc):
            pytest.skip(str(exc))
        raise
    assert set(paths) == {"mesh", "image", "spec"}
    assert os.path.basename(paths["mesh"]) == "cow_fig3_deformed.obj"
    assert os.path.basename(paths["image"]) == "cow_fig3.png"
    out = mdio.read(paths["mesh"])
    assert out.points.shape == g.points.shape
    np.testing.assert_array_equal(out.faces, g.faces)
    d = md.Deformer.from_spec(paths["spec"])
    np.testing.assert_allclose(out.points, d(g.points), atol=1e-6)
    img = np.asarray(o3d.io.read_image(paths["image"]))
    assert img.shape == (120, 2 * 160 + 8, 3)
    left, right = img[:, :160], img[:, -160:]
    for panel in (left, right):
        assert 0.05 < (panel < 250).any(axis=2).mean() < 0.9  # a cow on a white background
    assert not np.array_equal(left, right)
    # the constraint is drawn: red pixels (segment) and blue ones (region of influence) on the left
    red = (left[:, :, 0] > 150) & (left[:, :, 1] < 90) & (left[:, :, 2] < 90)
    blue = (left[:, :, 2] > 180) & (left[:, :, 0] < 170)
    assert red.sum() > 0 and blue.sum() > 20
    assert sorted(os.listdir(tmp_path / "out")) == ["cow_fig3.png", "cow_fig3_deformed.obj", "cow_fig3_spec.json"]


def test_run_demo_other_figure_without_picture(tmp_path, data_dir):
    from metadeform.demo import run_demo

    g = _cow()
    if not os.path.isfile(os.path.join(data_dir, "fig6_cow_sphere.json")):
        pytest.skip("no data/ folder")
    paths = run_demo(tmp_path, spec=os.path.join(data_dir, "fig6_cow_sphere.json"), image=False)
    assert set(paths) == {"mesh", "spec"}
    out = mdio.read(paths["mesh"])
    moved = np.linalg.norm(out.points - g.points, axis=1) > 1e-9
    assert moved.any() and (g.points[moved, 2] > 0.3).all()  # only the head moves


@pytest.mark.render
def test_run_animation_strip(tmp_path, data_dir):
    o3d = pytest.importorskip("open3d")
    from metadeform.demo import run_animation
    from metadeform.spec import load_spec

    _cow()
    path = os.path.join(data_dir, "fig8_cow_sphere_animation.json")
    if not os.path.isfile(path):
        pytest.skip("no data/ folder")
    anim = load_spec(path)
    keys = anim["constraints"][0]["offset"]["keys"]
    paths = run_animation(anim, tmp_path, name="fig8", width=80, height=60)
    assert len(paths["frames"]) == len(keys)  # one frame per key time
    img = np.asarray(o3d.io.read_image(paths["image"]))
    assert img.shape[1] == len(keys) * 80 + (len(keys) - 1) * 8


def test_run_demo_teapot_spec_deforms_the_teapot(tmp_path):
    # the teapot spec deforms the teapot (tessellated from Newell's patches), not the cow
    from metadeform import examples
    from metadeform.demo import run_demo
    from metadeform.gallery.teapot import teapot_mesh

    paths = run_demo(tmp_path, spec=examples.path("fig4_teapot_polygons"), image=False)
    assert os.path.basename(paths["mesh"]) == "teapot_fig4_deformed.obj"
    verts, _ = teapot_mesh()
    out = mdio.read(paths["mesh"])
    assert out.points.shape == verts.shape
    d = md.Deformer.from_spec(examples.path("fig4_teapot_polygons"))
    np.testing.assert_allclose(out.points, d(verts), atol=1e-6)


def test_run_demo_refuses_an_unknown_model(tmp_path):
    from metadeform.demo import run_demo

    spec = {"model": "bunny", "constraints": [{"kind": "point", "center": [0, 0, 0], "radius": 1, "offset": [0, 0, 0]}]}
    with pytest.raises(md.InputError, match="spec.model: this spec is made for the 'bunny' model"):
        run_demo(tmp_path, spec=spec, image=False)
    assert not os.listdir(tmp_path)
