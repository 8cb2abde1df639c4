"""Animations (metadeform.animate, ``metadeform animate``): frames of a keyed spec, streamed, and movies."""

import json
import os

import numpy as np
import pytest
from io_files import make_mesh, ply_bytes

import metadeform as md
from metadeform import io as mdio
from metadeform.animate import animate, frame_specs
from metadeform.cli import main
from metadeform.spec import spec_at

KEYED = {
    "constraints": [
        {
            "kind": "point",
            "center": [0.0, {"keys": [[1.0, 0.0], [3.0, 2.0]], "interp": "cubic"}, 0.0],
            "radius": {"keys": [[1.0, 8.0], [2.0, 12.0], [3.0, 10.0]]},
            "offset": {"keys": [[1.0, [0.0, 0.0, 0.0]], [3.0, [1.0, 2.0, 0.5]]]},
            "metric": {"blend": {"keys": [[1.0, 0.0], [3.0, 1.0]]}},
        }
    ]
}


@pytest.fixture
def ply_file(tmp_path, rng):
    mesh = make_mesh(rng, n=300)
    path = tmp_path / "in.ply"
    path.write_bytes(ply_bytes("binary_little_endian", mesh))
    return path


def test_frames_equal_the_spec_at_their_times(tmp_path, ply_file):
    before = ply_file.read_bytes()
    r = animate(KEYED, ply_file, tmp_path / "out", frames=5, progress=False)
    assert [os.path.basename(p) for p in r.frames] == [f"frame_{k:04d}.ply" for k in range(5)]
    # frame k at t0 + k (t_last - t0) / (N - 1), t0 = 1 and t_last = 3
    np.testing.assert_allclose(r.times, [1.0 + k * 2.0 / 4 for k in range(5)], rtol=0, atol=0)
    src = mdio.read(ply_file)
    for t, path in zip(r.times, r.frames):
        out = mdio.read(path)
        expected = md.Deformer.from_spec(spec_at(KEYED, t))(src.points)
        np.testing.assert_array_equal(out.points, expected)
        for name, values in src.attributes.items():  # every attribute kept
            np.testing.assert_array_equal(out.attributes[name], values)
    assert r.moved[0] == 0 and r.moved[-1] > 0
    assert ply_file.read_bytes() == before  # the input is never modified


def test_frames_carry_the_spec_base(tmp_path, ply_file):
    """A spec's global base moves every frame (B(P) plus the keyed constraints at P)."""
    spec = dict(KEYED, base={"translate": [0.0, 0.0, 0.25]})
    r = animate(spec, ply_file, tmp_path / "out", frames=3, progress=False)
    src = mdio.read(ply_file)
    for t, path in zip(r.times, r.frames):
        expected = md.Deformer.from_spec(spec_at(spec, t))(src.points)
        np.testing.assert_array_equal(mdio.read(path).points, expected)
    assert r.moved[0] == len(src.points)  # the base moves every point, from the first frame on


def test_default_frames_are_the_key_times_and_legacy_files_still_work(tmp_path):
    times, specs, _ = frame_specs(KEYED)
    assert times == [1.0, 2.0, 3.0] and specs[1]["constraints"][0]["radius"] == 12.0
    base = {"constraints": [{"kind": "point", "center": [0, 0, 0], "radius": 1.0, "offset": [0, 0, 0]}]}
    (tmp_path / "base.json").write_text(json.dumps(base))
    legacy = {"spec": "base.json", "offsets": [[0, 0, 0], [0, 0.1, 0], [0, 0.3, 0]]}
    (tmp_path / "a_animation.json").write_text(json.dumps(legacy))
    times, specs, _ = frame_specs(tmp_path / "a_animation.json", frames=5)
    assert times == [0.0, 0.5, 1.0, 1.5, 2.0]
    np.testing.assert_allclose(specs[3]["constraints"][0]["offset"], [0, 0.2, 0])


def test_cli_animate_writes_frames_quietly_off_a_terminal(tmp_path, ply_file, capsys):
    spec = tmp_path / "keyed.json"
    spec.write_text(json.dumps(KEYED))
    assert main(["animate", str(spec), str(ply_file), "--frames", "3", "-o", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert out.strip() == f"{tmp_path / 'o'}: 3 frames (t = 1 .. 3), 300 points each"  # no bar: not a terminal
    assert sorted(os.listdir(tmp_path / "o")) == ["frame_0000.ply", "frame_0001.ply", "frame_0002.ply"]
    assert main(["validate", str(spec)]) == 0  # validate accepts a keyed spec


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        ({"kind": {"keys": [[0, 1]]}}, r"constraints\[0\]\.kind: cannot be keyed"),
        (
            {"radius": {"keys": [[0, 1.0], [1, -1.0]]}},
            r"constraints\[0\]\.radius: must be > 0, got -1 \(in the spec at key time t = 1\)",
        ),
        (
            {"potential": {"keys": [[0, "wyvill"]]}},
            r"constraints\[0\]\.potential\.keys\[0\]: a keyed value must be a number",
        ),
    ],
)
def test_cli_animate_errors_name_the_spec_path_and_write_nothing(tmp_path, ply_file, capsys, entry, message):
    import re

    c = {"kind": "point", "center": [0, 0, 0], "radius": 1.0, "offset": [0, 0.1, 0]}
    c.update(entry)
    spec = tmp_path / "bad.json"
    spec.write_text(json.dumps({"constraints": [c]}))
    assert main(["animate", str(spec), str(ply_file), "--frames", "3", "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(message, err[0]), err
    assert not (tmp_path / "o").exists()


@pytest.mark.render
def test_animate_movie(tmp_path, rng):
    pytest.importorskip("open3d")
    iio = pytest.importorskip("imageio.v3")
    pytest.importorskip("imageio_ffmpeg")
    import sys

    sys.path.insert(0, os.path.dirname(__file__))
    from meshes import icosphere, write_obj

    V, F = icosphere(2)
    write_obj(tmp_path / "ball.obj", V, F)
    spec = {
        "constraints": [
            {
                "kind": "point",
                "center": [1.2, 0, 0],
                "radius": 1.0,
                "offset": {"keys": [[0, [0, 0, 0]], [1, [0.3, 0, 0]]]},
            }
        ]
    }
    kw = dict(frames=4, movie=True, width=95, height=71, direction=(0, 0, 1), progress=False)  # the bulge in profile
    r = animate(spec, tmp_path / "ball.obj", tmp_path / "m", **kw)
    gif = iio.imread(r.gif, index=None)
    assert gif.shape[0] == 4 and gif.shape[1:3] == (72, 96)  # rounded up to even sizes for H.264
    assert not np.array_equal(gif[0], gif[-1])
    mp4 = iio.imread(r.mp4, index=None, plugin="FFMPEG")
    assert mp4.shape[0] == 4
    assert (gif[-1] < 245).any(axis=2).mean() > 0.05  # the ball is drawn
    assert sorted(os.listdir(tmp_path / "m")) == ["animation.gif", "animation.mp4"] + [
        f"frame_{k:04d}.obj" for k in range(4)
    ]
