"""The editor without a browser: a viser server on port 0 driven through its actions (what the
panel's controls and the gizmos call), the scene's pick of a click ray, landmarks and the fit."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

pytest.importorskip("viser")

from metadeform import io
from metadeform.deformer import Deformer
from metadeform.edit import Editor
from metadeform.errors import MetadeformWarning
from metadeform.process import deform_file


def terrain(n: int = 120) -> np.ndarray:
    g = np.linspace(0.0, 1.0, n)
    x, y = np.meshgrid(g, g)
    return np.stack([x.ravel(), y.ravel(), 0.03 * np.sin(6 * x).ravel() * np.cos(5 * y).ravel()], axis=1)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("edit")
    np.save(d / "scan.npy", terrain())
    (d / "spec.json").write_text(
        json.dumps(
            {"constraints": [{"kind": "point", "center": [0.5, 0.5, 0.0], "radius": 0.25, "offset": [0, 0, 0.1]}]}
        )
    )
    return d


@pytest.fixture
def editor(files):
    e = Editor(files / "scan.npy", spec=files / "spec.json", output=files / "out.json", port=0, max_points=5000)
    yield e
    e.close()


def test_fields_gizmos_undo_and_save(editor, files):
    assert editor.frame.moved > 0 and len(editor.sample.points) == 5000
    editor.field("radius", "0.3")
    assert editor.wait_idle() and editor.state.entry(0)["radius"] == 0.3
    editor.field("radius", "-1")
    assert "constraints[0].radius: must be &gt; 0, got -1" in editor.panel.message.content
    assert editor.state.entry(0)["radius"] == 0.3
    tip = np.array([0.5, 0.5, 0.0]) + [0.05, 0, 0.12]
    for phase in ("start", "update", "end"):  # the offset arrow's tip gizmo
        editor._on_gizmo("offset", None, tip, phase)
    assert editor.wait_idle() and np.allclose(editor.state.entry(0)["offset"], [0.05, 0, 0.12])
    editor.undo()
    assert editor.wait_idle() and editor.state.entry(0)["offset"] == [0.0, 0.0, 0.1]
    editor.redo()
    assert editor.save() == str(files / "out.json")
    deform_file(Deformer.from_spec(files / "out.json"), files / "scan.npy", files / "out.npy")
    out = np.load(files / "out.npy")
    assert editor.wait_idle()
    assert np.array_equal(out[editor.sample.index], editor.preview.deformed)
    assert np.array_equal(editor.scene.shown(), (out[editor.sample.index] - editor.preview.origin).astype(np.float32))


def test_a_click_places_the_next_constraint(editor):
    target = np.array([0.25, 0.75, 0.0])
    k = int(np.argmin(np.linalg.norm(editor.sample.points[:, :2] - target[:2], axis=1)))
    seen = editor.frame.positions[k].astype(np.float64)
    origin = seen + [0.0, 0.0, 2.0]

    class Click:
        ray_origin = tuple(origin)
        ray_direction = (0.0, 0.0, -1.0)

    editor._on_click(Click())
    editor.add("triangle")
    assert editor.wait_idle() and len(editor.state) == 2 and editor.selected == 1
    assert np.allclose(np.mean(editor.state.entry(1)["vertices"], axis=0)[:2], editor.sample.points[k, :2], atol=0.1)
    editor.add("sphere")  # no click since: at the view centre
    assert editor.wait_idle() and np.allclose(editor.state.entry(2)["center"][:2], [0.5, 0.5])


def test_landmarks_fit_live_and_save(editor, files):
    editor.landmark_mode(True)
    pts = editor.frame.positions.astype(np.float64)
    for x, y in [(0.3, 0.3), (0.7, 0.3), (0.5, 0.7)]:
        k = int(np.argmin(np.linalg.norm(editor.sample.points[:, :2] - [x, y], axis=1)))

        class Click:
            ray_origin = tuple(pts[k] + [0, 0, 2.0])
            ray_direction = (0.0, 0.0, -1.0)

        editor._on_click(Click())
    assert editor.wait_idle() and len(editor.landmarks) == 3
    source = editor.landmarks.sources[0]
    editor.select_landmark(0)
    editor.landmark_target(json.dumps((source + [0, 0, 0.05]).tolist()))
    assert editor.wait_idle()
    k = int(np.flatnonzero(np.all(editor.sample.points == source, axis=1))[0])
    assert np.allclose(editor.preview.deformed[k], source + [0, 0, 0.05], atol=1e-9)  # landed exactly
    editor._on_target_gizmo(source + [0.0, 0.01, 0.04], "update")  # its target's gizmo dragged
    assert editor.wait_idle() and np.array_equal(editor.landmarks.targets[0], source + [0.0, 0.01, 0.04])
    assert editor.scene._target_index == 0
    editor.landmark_target(json.dumps((source + [0, 0, 0.05]).tolist()))
    assert editor.wait_idle()
    editor.landmark_target("[1, 2]")
    assert "landmarks[0].target" in editor.panel.message.content
    path = editor.save_landmarks()
    assert path == str(files / "out.landmarks.csv")
    pairs = io.landmarks.load_landmarks(path)
    assert pairs.names == ("L1", "L2", "L3") and np.array_equal(pairs.target[0], source + [0, 0, 0.05])


def test_another_host_is_a_warning(files):
    with pytest.warns(MetadeformWarning, match="anyone who can reach this port can edit"):
        e = Editor(files / "scan.npy", host="0.0.0.0", port=0)
    e.close()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Editor(files / "scan.npy", port=0).close()


def test_grid_constraints_are_shown_and_kept(files):
    np.save(files / "fragment.npy", terrain(20)[:, :] * [0.2, 0.2, 1.0] + [0.1, 0.1, 0.0])
    spec = files / "grid.json"
    points = {"kind": "points", "path": "fragment.npy", "radius": 0.05, "offset": [0, 0, 0.02]}
    spec.write_text(json.dumps({"constraints": [points]}))
    e = Editor(files / "scan.npy", spec=spec, output=files / "grid-out.json", port=0)
    try:
        assert e.frame.moved > 0 and e.scene._drawn == 1
        e.add("point")
        e.field("radius", "0.1")
        assert e.wait_idle() and e.save() == str(files / "grid-out.json")
        saved = json.loads((files / "grid-out.json").read_text())["constraints"]
        assert saved[0] == points and saved[1]["radius"] == 0.1
    finally:
        e.close()


def test_command_line_errors(files, capsys):
    from metadeform import cli

    assert cli.main(["edit", str(files / "missing.npy"), "--no-browser"]) == 2
    assert cli.main(["edit", str(files / "scan.npy"), "--max-points", "0"]) == 2
    (files / "bad.json").write_text(
        json.dumps({"constraints": [{"kind": "point", "center": [0, 0, 0], "radius": -1, "offset": [0, 0, 1]}]})
    )
    assert cli.main(["edit", str(files / "scan.npy"), "--spec", str(files / "bad.json"), "--no-browser"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err == [
        f"metadeform: error: {files / 'missing.npy'}: no such file",
        "metadeform: error: edit: argument --max-points: expected a point count >= 1 (e.g. 1e6), got '0' (see --help)",
        "metadeform: error: constraints[0].radius: must be > 0, got -1",
    ]


def test_folds_are_shown(editor):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        editor.field("offset", "[0.3, 0, 0]")  # |dD| x max slope > 1: the map folds
    assert editor.wait_idle() and editor.frame.folded > 0 and editor.frame.min_det <= 0
    status = editor.panel.status.content
    assert f"fold: det J &lt;= 0 at {editor.frame.folded:,} points" in status
    assert "can fold space" in status  # the deformer's warning
    from metadeform.edit.preview import FOLD_COLOR

    assert (editor.frame.colors == FOLD_COLOR).all(axis=1).sum() == editor.frame.folded


@pytest.mark.slow
@pytest.mark.parametrize("signum", [2, 15])
def test_ctrl_c_is_the_editors_normal_end(files, signum):
    """SIGINT or SIGTERM stops the server: exit 0, 'stopped', no 'interrupted ... nothing written'
    (what was saved stays saved)."""
    import subprocess
    import sys

    p = subprocess.Popen(
        [sys.executable, "-m", "metadeform", "edit", str(files / "scan.npy"), "--no-browser", "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    first = p.stdout.readline()  # the URL: the server is up
    assert first.startswith("metadeform edit: http://127.0.0.1:"), first
    p.send_signal(signum)
    out, err = p.communicate(timeout=60)
    # (viser prints "(viser) Server stopped" from its own thread, unconditionally)
    assert p.returncode == 0 and err == "" and "metadeform edit: stopped" in out.splitlines(), (p.returncode, out, err)


def test_landmarks_are_read_from_the_files_fit_reads(files):
    """--landmarks: MeshLab PickPoints files paired by name, one .pp (targets where the points are),
    a CSV of pairs; a landmark clicked afterwards gets a name of its own."""
    from metadeform.io.landmarks import Landmarks, write_landmarks, write_points

    src = np.array([[0.2, 0.2, 0.0], [0.8, 0.3, 0.01], [0.5, 0.7, 0.02]])
    dst = src + [0.0, 0.0, 0.05]
    write_points(files / "src.pp", ["a", "b", "c"], src)
    write_points(files / "dst.pp", ["c", "a", "b"], dst[[2, 0, 1]])
    write_landmarks(files / "pairs.csv", Landmarks(("L2", "b", "c"), src, dst))
    cases = [
        ((files / "src.pp", files / "dst.pp"), ["a", "b", "c"], dst),
        (files / "src.pp", ["a", "b", "c"], src),
        (files / "pairs.csv", ["L2", "b", "c"], dst),
    ]
    for landmarks, names, targets in cases:
        e = Editor(files / "scan.npy", spec=files / "spec.json", port=0, max_points=5000, landmarks=landmarks)
        try:
            assert e.landmarks.names == names
            assert np.array_equal(e.landmarks.sources, src) and np.array_equal(e.landmarks.targets, targets)
            k = e.landmarks.add([0.1, 0.1, 0.0])
            assert len(set(e.landmarks.names)) == 4 and e.landmarks.names[k] not in names
        finally:
            e.close()
