"""The Blender bench section: Blender's SMOOTH falloff is the Bezier potential [1, 1, 0, 0], Hook
and Warp modifiers (bpy) move the vertices as the equal point constraints do, and a missing bpy is
named with the command that installs it."""

import io

import numpy as np
import pytest

import metadeform as md
from metadeform.bench import SECTIONS, blender, run_bench
from metadeform.errors import MissingDependencyError


def _need_bpy():
    reason = blender.bpy_missing()
    if reason is not None:
        pytest.skip(f"bpy is not installed ({reason}); install it with: {blender.INSTALL}")


def test_section_is_registered():
    assert "blender" in SECTIONS


def test_smooth_falloff_is_the_bezier_potential():
    """Blender's hook_falloff, SMOOTH: u = 1 - |P - C| / R, f = 3 u^2 - 2 u^3 (0 beyond R)."""
    center, radius, offset = np.array([0.1, -0.2, 0.3]), 0.7, np.array([0.05, -0.02, 0.04])
    d = md.Deformer.from_spec(blender.smooth_falloff_spec([center], [offset], [radius]))
    t = np.linspace(0.0, 1.2, 241)
    direction = np.array([2.0, -1.0, 2.0]) / 3.0
    pts = center + t[:, None] * radius * direction
    u = np.clip(1.0 - np.linalg.norm(pts - center, axis=1) / radius, 0.0, None)
    expected = pts + (3 * u**2 - 2 * u**3)[:, None] * offset
    np.testing.assert_allclose(d(pts), expected, rtol=0, atol=1e-15)


def test_octant_hooks_reach_disjoint_vertices():
    centers, offsets, radii = blender.octant_hooks(8, np.random.default_rng(0))
    gap = np.linalg.norm(centers[:, None] - centers[None], axis=2) + np.eye(8) * 10
    # a vertex moved by one hook stays out of every other hook's reach
    assert (gap - radii[:, None] - radii[None] - 2 * np.linalg.norm(offsets, axis=1).max() > 0).all()
    assert blender.octant_hooks(1, np.random.default_rng(0))[0].shape == (1, 3)
    with pytest.raises(ValueError, match="k: expected 1 to 8 hooks, got 9"):
        blender.octant_hooks(9, np.random.default_rng(0))


def test_missing_bpy_is_named_with_the_install_command(monkeypatch, tmp_path):
    monkeypatch.setenv("METADEFORM_BPY", str(tmp_path / "no-bpy-here"))
    with pytest.raises(MissingDependencyError, match=r"needs bpy: no folder .*no-bpy-here; install it with: make bpy"):
        blender.rows([100], 1)
    out = io.StringIO()
    assert "blender" not in run_bench(sections=["blender"], repeat=1, out=out)
    assert "## blender: skipped (metadeform bench (blender section) needs bpy" in out.getvalue()
    assert 'pip install --target .bpy "bpy>=5,<6"' in out.getvalue()


@pytest.mark.parametrize("k", [1, 8])
@pytest.mark.parametrize("kind", ["hook", "warp"])
def test_modifiers_move_the_vertices_as_the_point_constraints(kind, k):
    _need_bpy()
    rng = np.random.default_rng(11)
    pts = rng.uniform(-1.0, 1.0, (20_000, 3)).astype(np.float32)
    centers, offsets, radii = blender.octant_hooks(k, rng)
    ref = md.Deformer.from_spec(blender.smooth_falloff_spec(centers, offsets, radii))(pts)
    assert ref.dtype == np.float32
    moved = (ref != pts).any(axis=1)
    assert moved.sum() > 200 * k and not moved.all()
    with blender.BlenderScene(pts, centers, offsets, radii, kind) as scene:
        assert scene.run() > 0
        got = scene.positions()
    assert got.dtype == np.float32 and got.shape == pts.shape
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-6)


def test_rows_small():
    _need_bpy()
    rows = blender.rows([20_000], 1)
    assert [r["case"].split()[:2] for r in rows] == [
        ["metadeform", "Deformer(points,"],
        ["metadeform,", 'precision="float32"'],
        ["Blender", "Hook"],
        ["Blender", "Warp"],
    ]
    for r in rows:
        assert r["N"] == 20_000 and r["K"] == 8 and r["seconds"] > 0 and r["max_abs_diff"] <= 1e-6
    assert rows[0]["x metadeform"] == 1.0 and rows[1]["x metadeform float32"] == 1.0


def test_a_failing_blender_is_reported_with_its_message():
    _need_bpy()
    from metadeform.errors import ResourceError

    with pytest.raises(ResourceError, match=r"Blender stopped \(exit status 1\): .*kind: expected 'hook' or 'warp'"):
        blender.BlenderScene(np.zeros((4, 3)), np.zeros((1, 3)), np.zeros((1, 3)), [0.5], kind="lattice")
