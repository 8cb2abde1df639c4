"""The paper's experiments (metadeform.gallery): each checked for the property the paper states for
it, then the whole gallery made at a reduced size, every picture present and showing its constraint."""

import os

import numpy as np
import pytest

import metadeform as md
from metadeform import examples
from metadeform import io as mdio


def _cow():
    pytest.importorskip("pymeshlab")
    from metadeform.models import cow_path

    return mdio.read(cow_path())


def test_fig6_only_vertices_inside_the_influence_sphere_move():
    pts = _cow().points
    d = md.Deformer.from_spec(examples.path("fig6_cow_sphere"))
    c = d.to_spec()["constraints"][0]
    reach = c["sphere_radius"] + c["radius"]
    dist = np.linalg.norm(pts - np.asarray(c["center"]), axis=1)
    moved = np.linalg.norm(d.displacement(pts), axis=1) > 0
    assert moved.sum() > 50
    assert (dist[moved] < reach).all()
    assert moved[dist < 0.98 * reach].all()


@pytest.mark.seed(6)
def test_fig3_points_on_the_segment_move_by_exactly_the_offset(rng):
    d = md.Deformer.from_spec(examples.path("fig3_cow_segment"))
    c = d.to_spec()["constraints"][0]
    a, b, off = (np.asarray(c[k]) for k in ("start", "end", "offset"))
    on = a + rng.random(200)[:, None] * (b - a)
    np.testing.assert_allclose(d.displacement(on), np.broadcast_to(off, on.shape), rtol=1e-12, atol=1e-15)
    # and the cow's back beside it (within 1 cm) moves by nearly the whole offset
    pts = _cow().points
    t = np.clip((pts - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
    near = np.linalg.norm(pts - (a + t[:, None] * (b - a)), axis=1) < 0.01
    assert near.sum() > 3
    assert (d.displacement(pts[near])[:, 1] > 0.99 * off[1]).all()


def test_fig4_both_plates_move_by_their_offsets():
    from metadeform.gallery.teapot import teapot_mesh

    d = md.Deformer.from_spec(examples.path("fig4_teapot_polygons"))
    verts, _ = teapot_mesh(8)
    disp = d.displacement(verts)
    for c in d.to_spec()["constraints"]:
        plate = np.asarray(c["vertices"])
        samples = np.vstack([plate, plate.mean(axis=0), 0.5 * (plate + np.roll(plate, 1, axis=0))])
        np.testing.assert_allclose(d.displacement(samples), np.broadcast_to(c["offset"], samples.shape), atol=1e-12)
    # the plates' regions of influence are apart: every vertex that moves, moves along one plate's
    # offset, and both plates move some (the lid's knob, the handle's end)
    moved = np.linalg.norm(disp, axis=1) > 0
    offsets = [np.asarray(c["offset"], float) for c in d.to_spec()["constraints"]]
    along = [np.linalg.norm(np.cross(disp, o), axis=1) < 1e-12 * np.linalg.norm(o) for o in offsets]
    along = [a & (disp @ o > 0) & moved for a, o in zip(along, offsets)]
    assert along[0].any() and along[1].any()
    assert (along[0] | along[1])[moved].all()
    assert np.count_nonzero(moved) < len(verts) // 2  # the body stays
    knob = np.argmax(verts[:, 1])  # the top of the knob, 0.15 below the lid's plate
    assert disp[knob] @ offsets[0] > 0.9 * offsets[0] @ offsets[0]


def _red(img):
    """Pixels of the constraint's red (viz.COLORS['constraint'], shaded or not), never a heat color."""
    r, g, b = (img[:, :, k].astype(int) for k in range(3))
    return (r > 150) & (g < 80) & (b < 80) & (r - g > 100)


@pytest.fixture(scope="module")
def gallery(tmp_path_factory):
    pytest.importorskip("open3d")
    pytest.importorskip("PIL")
    pytest.importorskip("imageio")
    _cow()
    from metadeform.gallery import Settings, run_gallery

    out = tmp_path_factory.mktemp("gallery")
    small = Settings(width=160, height=120, frames=3, strip=3, slice_size=64, subdivide=1, teapot_resolution=4, fps=5)
    lines = []
    return out, run_gallery(out, settings=small, log=lines.append), lines


@pytest.mark.render
def test_gallery_makes_every_figure(gallery):
    from metadeform.gallery import FIGURES

    out, paths, lines = gallery
    assert len(lines) == len(FIGURES)
    for name in FIGURES:
        assert name in paths and os.path.isfile(paths[name]), name
    for name in ("fig7_animation", "fig8_morph", "ext_blend"):
        for ext in ("gif", "mp4"):
            assert os.path.getsize(paths[f"{name}.{ext}"]) > 0
    assert not [p for p in os.listdir(out) if p.startswith(".") or p.endswith(".tmp")]  # no temporary file left


@pytest.mark.parametrize(
    "name",
    [
        "fig1_slices",
        "fig1_closeups",
        "fig3_segment",
        "fig4_teapot",
        "fig5_plate",
        "fig6_sphere",
        "fig7_animation",
        "fig8_morph",
        "ext_bezier_plateau",
        "ext_anisotropic",
        "ext_blend",
    ],
)
@pytest.mark.render
def test_every_picture_shows_its_constraint(gallery, name):
    import imageio.v3 as iio

    img = iio.imread(gallery[1][name])
    assert img.ndim == 3 and img.shape[0] >= 64
    assert _red(img).sum() > 2, name  # the constraint is drawn and visible
    assert 0.02 < (img < 245).any(axis=2).mean() < 0.98  # not blank, not all one color


@pytest.mark.render
def test_wireframe_is_drawn(gallery):
    import imageio.v3 as iio

    img = iio.imread(gallery[1]["fig2_wireframe"])
    dark = (img < 120).all(axis=2)
    assert 0.02 < dark.mean() < 0.6


@pytest.mark.render
def test_gallery_movies_have_every_frame(gallery):
    import imageio.v3 as iio

    frames = iio.imread(gallery[1]["fig8_morph.gif"], index=None)
    assert frames.shape[0] == 3
    assert not np.array_equal(frames[0], frames[-1])
    movie = iio.imread(gallery[1]["fig8_morph.mp4"], index=None, plugin="FFMPEG")
    assert movie.shape[0] == 3 and movie.shape[1:3] == (120, 160)


@pytest.mark.render
def test_gallery_takes_another_teapot_and_refuses_unknown_figures(tmp_path):
    pytest.importorskip("open3d")
    _cow()
    from metadeform.gallery import Settings, run_gallery
    from metadeform.gallery.teapot import write_teapot

    mesh = write_teapot(tmp_path / "mine.ply", resolution=3)
    small = Settings(width=80, height=60, teapot_resolution=3)
    paths = run_gallery(tmp_path / "g", teapot=mesh, figures=["fig4_teapot"], settings=small)
    assert set(paths) == {"fig4_teapot"}
    with pytest.raises(md.InputError, match="figures: unknown figure 'fig9'"):
        run_gallery(tmp_path / "g", figures=["fig9"], settings=small)


@pytest.mark.render
def test_cli_demo_all(tmp_path, capsys):
    pytest.importorskip("open3d")
    _cow()
    from metadeform.cli import main

    out = tmp_path / "g"
    thumbs = tmp_path / "t"
    args = ["demo", "--all", "--figures", "fig1_slices,fig6_sphere", "-o", str(out), "--thumbnails", str(thumbs)]
    assert main(args) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("fig1_slices: fig1_slices.png (") and lines[1].startswith("fig6_sphere: fig6_sphere.png")
    assert lines[2] == f"{out}: 2 files" and lines[3] == f"{thumbs}: 2 thumbnails"
    assert sorted(os.listdir(thumbs)) == ["fig1_slices.png", "fig6_sphere.png"]
    assert main(["demo", "--all", "--figures", "fig9", "-o", str(tmp_path / "h")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "figures: unknown figure 'fig9'" in err[0]
    assert not (tmp_path / "h").exists()
