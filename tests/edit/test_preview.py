"""The editor's preview: at most N points, drawn uniformly while the file is streamed; deformed as
``metadeform deform`` deforms the file (bit for bit at the sampled points), colored by f, folds
in their own color."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import metadeform as md
from metadeform import io
from metadeform.edit.preview import FOLD_COLOR, REST_COLOR, Preview, sample_file, sample_points
from metadeform.process import deform_file


@settings(max_examples=40, deadline=None)
@given(n=st.integers(0, 3000), cap=st.integers(1, 4000), seed=st.integers(0, 5))
def test_sample_keeps_at_most_n_in_file_order(n, cap, seed):
    pts = np.random.default_rng(seed).random((n, 3))
    s = sample_points(pts, cap, seed=seed)
    assert len(s.points) == min(n, cap) and s.total == n
    assert np.all(np.diff(s.index) > 0)
    assert np.array_equal(s.points, pts[s.index])
    assert s.method == ("all" if n <= cap else "random")
    assert np.array_equal(sample_points(pts, cap, seed=seed).index, s.index)  # the same seed, the same points


def test_non_finite_points_are_left_out():
    pts = np.random.default_rng(0).random((100, 3))
    pts[[3, 50]] = np.nan
    s = sample_points(pts, 1000)
    assert len(s.points) == 98 and 3 not in s.index and "2 not finite" in s.describe()


@pytest.mark.parametrize("ext", ["npy", "ply", "xyz"])
def test_a_streamed_file_gives_the_sample_of_its_array(tmp_path, ext):
    pts = np.random.default_rng(2).random((5000, 3))
    path = tmp_path / f"scan.{ext}"
    io.write(io.Geometry(points=pts, normals=None, faces=None), path)
    stored = io.read(path).points
    s = sample_file(path, 1234, seed=7)
    ref = sample_points(stored, 1234, seed=7)
    assert np.array_equal(s.index, ref.index) and np.array_equal(s.points, ref.points)
    assert s.points.dtype == stored.dtype


def test_the_preview_is_the_files_deformation_bit_for_bit(tmp_path):
    rng = np.random.default_rng(3)
    pts = rng.random((20000, 3))
    src = tmp_path / "scan.ply"
    io.write(io.Geometry(points=pts, normals=None, faces=None), src)
    spec = {
        "constraints": [
            {"kind": "segment", "start": [0.2, 0.5, 0.5], "end": [0.8, 0.5, 0.5], "radius": 0.3, "offset": [0, 0, 0.05]}
        ]
    }
    d = md.Deformer.from_spec(spec)
    preview = Preview(sample_file(src, 3000, seed=1))
    frame = preview.deform(d)
    deform_file(d, src, tmp_path / "out.ply")
    out = io.read(tmp_path / "out.ply").points
    assert np.array_equal(preview.deformed, out[preview.sample.index])
    sent = (out[preview.sample.index] - preview.origin).astype(np.float32)
    assert np.array_equal(frame.positions, sent)
    moved = np.any(out[preview.sample.index] != preview.sample.points, axis=1)
    assert frame.moved == moved.sum() > 0
    assert np.all(frame.colors[~moved] == REST_COLOR) and not np.any(np.all(frame.colors[moved] == REST_COLOR, axis=1))


def test_only_the_blocks_that_change_are_sent():
    from metadeform.edit.preview import BLOCK

    pts = np.random.default_rng(4).random((5 * BLOCK, 3))
    preview = Preview(sample_points(pts))
    assert np.array_equal(preview.sample.points, pts[preview.sample.index])
    first = preview.deform(md.Deformer([md.Point(center=[0.1, 0.1, 0.1], radius=0.1, offset=[0, 0, 0.02])]))
    assert np.array_equal(first.blocks, np.arange(5))  # the first frame: all
    moved = lambda: np.flatnonzero(np.any(preview.deformed != preview.sample.points, axis=1)) // BLOCK  # noqa: E731
    near = set(moved())
    frame = preview.deform(md.Deformer([md.Point(center=[0.9, 0.9, 0.9], radius=0.1, offset=[0, 0, 0.02])]))
    far = set(moved())
    assert set(frame.blocks) == near | far and len(near | far) < 5
    assert np.array_equal(frame.positions, (preview.deformed - preview.origin).astype(np.float32))
    assert np.all(frame.colors[np.all(preview.deformed == preview.sample.points, axis=1)] == REST_COLOR)


def test_colors_follow_f_and_folds_have_their_own():
    pts = np.stack([np.linspace(-1, 1, 2001), np.zeros(2001), np.zeros(2001)], axis=1)
    preview = Preview(sample_points(pts))
    pts = preview.sample.points  # in the preview's order
    gentle = md.Deformer([md.Point(center=[0, 0, 0], radius=0.5, offset=[0, 0, 0.1])])
    frame = preview.deform(gentle)
    assert frame.folded == 0 and 0 < frame.min_det <= 1
    centre = int(np.argmin(np.abs(pts[:, 0])))
    lut_top = preview._lut[255]
    assert np.array_equal(frame.colors[centre], lut_top)  # f = 1 on the constraint
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        folding = md.Deformer([md.Point(center=[0, 0, 0], radius=0.2, offset=[0.5, 0, 0])])
    frame = preview.deform(folding)
    det = np.linalg.det(folding.jacobian(pts))
    assert frame.folded == int((det <= 0).sum()) > 0 and frame.min_det == pytest.approx(det.min())
    assert np.all(frame.colors[det <= 0] == FOLD_COLOR)
