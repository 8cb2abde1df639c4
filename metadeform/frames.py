"""Pictures of deformed frames: one renderer for the demo, ``metadeform animate`` and the gallery.

:func:`render_frames` draws a sequence of deformed models (files or arrays) with one camera that
frames all of them (or a given box), the surface colored by how far it moved (as a fraction of the
largest offset) when the rest positions are given, and the constraints drawn (:mod:`metadeform.viz`):
on the first frame at rest, with their region of influence and the last frame's offset; on the
others where they pull space to (:func:`moved_spec`: each constraint translated by its offset).
:func:`write_movie` writes the images as a looping GIF and an H.264 MP4.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from .errors import InputError, require

__all__ = ["VIEW_DIRECTION", "moved_spec", "heat_colors", "render_frames", "write_movie"]

#: Default view: from the cow's right (-x), a little from the front (+z) and above (+y).
VIEW_DIRECTION = (-1.8, 0.55, 1.1)


def moved_spec(spec_or_deformer: Any) -> dict:
    """The spec with every constraint translated by its offset (where it pulls space to).

    Parameters
    ----------
    spec_or_deformer : dict, str, os.PathLike or Deformer
        See :func:`metadeform.viz.constraint_dicts`.

    Returns
    -------
    dict
        A spec: ``{"constraints": [...]}``.
    """
    from .constraints import translate_entry
    from .viz import constraint_dicts

    return {"constraints": [translate_entry(c, c["offset"]) for c in constraint_dicts(spec_or_deformer)]}


def heat_colors(fraction: np.ndarray) -> np.ndarray:
    """Vertex colors in [0, 1]: the mesh color where nothing moves, the heat map elsewhere.

    Parameters
    ----------
    fraction : (N,) float ndarray
        The fraction of the largest offset each vertex moves (clipped to [0, 1]).

    Returns
    -------
    (N, 3) float64 ndarray
    """
    from .gallery.fields import colormap
    from .render import MESH_COLOR

    f = np.clip(np.asarray(fraction, dtype=np.float64), 0.0, 1.0)
    heat = colormap(f)
    heat[f <= 1e-9] = MESH_COLOR
    return heat


def _largest_offset(specs: Sequence[Any]) -> float:
    from .viz import constraint_dicts

    norms = [float(np.linalg.norm(c["offset"])) for s in specs for c in constraint_dicts(s)]
    return max(norms, default=0.0) or 1.0


def _points_faces(frame: Any, faces: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """The points and triangles of a frame: a file (its own faces) or an (N, 3) array."""
    if isinstance(frame, (str, os.PathLike)):
        from . import io

        g = io.read(frame)
        return np.asarray(g.points, dtype=np.float64), g.faces
    return np.asarray(frame, dtype=np.float64), faces


def _geometry(o3d: Any, pts: np.ndarray, faces: np.ndarray | None, colors: np.ndarray | None) -> Any:
    """An Open3D mesh (with faces) or point cloud."""
    from .viz import model_mesh

    if faces is not None and len(faces):
        return model_mesh(pts, faces, colors)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    if colors is None:
        pc.paint_uniform_color([0.45, 0.38, 0.30])
    else:
        pc.colors = o3d.utility.Vector3dVector(colors)
    return pc


def render_frames(
    frames: Sequence[Any],
    specs: Sequence[Any] | None = None,
    *,
    faces: np.ndarray | None = None,
    rest: np.ndarray | None = None,
    width: int = 480,
    height: int = 360,
    direction: Sequence[float] | None = None,
    up: Sequence[float] = (0.0, 1.0, 0.0),
    box: np.ndarray | None = None,
    margin: float = 0.85,
    influence: bool = True,
) -> list[np.ndarray]:
    """Render deformed frames with one camera, each with its constraints drawn.

    Parameters
    ----------
    frames : sequence of str, os.PathLike or (N, 3) float ndarray
        Mesh or point files, or the deformed points of each frame (with ``faces`` for a mesh).
    specs : sequence of dict or Deformer, optional
        The spec (or the deformer) of each frame: drawn at rest on the first frame (its region of
        influence and the last frame's offset with it), where it pulls space to on the others.
    faces : (F, 3) int ndarray, optional
        Triangles of array frames (files bring their own).
    rest : (N, 3) float ndarray, optional
        The undeformed points: the surface is then colored by the fraction of the largest offset
        each point moves.
    width, height : int
        Image size in pixels (rounded up to even numbers, as H.264 needs).
    direction, up : (3,) array_like
        View direction (from the model towards the camera; default :data:`VIEW_DIRECTION`) and
        the image's up.
    box : (2, 3) array_like, optional
        What the camera frames, [lo, hi] in world units (default: every frame).
    margin : float
        The camera's margin (see :func:`metadeform.render.camera_for`).
    influence : bool
        Draw the region of influence on the first frame.

    Returns
    -------
    list of (height, width, 3) uint8 ndarray
    """
    from . import render, viz

    o3d = require("open3d", "metadeform.frames.render_frames", "pip install 'metadeform[render]'")
    if specs is not None and len(specs) != len(frames):
        raise InputError(f"specs: expected one per frame ({len(frames)}), got {len(specs)}")
    width, height = width + width % 2, height + height % 2
    largest = _largest_offset(specs) if specs is not None and rest is not None else 1.0
    geoms = []
    for frame in frames:
        pts, tri = _points_faces(frame, faces)
        colors = None
        if rest is not None and len(pts) == len(rest):
            colors = heat_colors(np.linalg.norm(pts - np.asarray(rest, dtype=np.float64), axis=1) / largest)
        geoms.append(_geometry(o3d, pts, tri, colors))
    view = VIEW_DIRECTION if direction is None else direction
    camera = render.camera_for(
        geoms if box is None else np.asarray(box, dtype=np.float64), direction=view, up=up, margin=margin
    )
    images = []
    for k, g in enumerate(geoms):
        scene = [g]
        if specs is not None and k == 0:
            scene += viz.constraint_geometry(specs[0], influence=influence, offsets=False, solid=False)
            scene += viz.constraint_geometry(specs[-1], influence=False, solid=False)
        elif specs is not None:
            scene += viz.constraint_geometry(moved_spec(specs[k]), influence=False, offsets=False, solid=False)
        images.append(render.render_geometries(scene, camera=camera, width=width, height=height))
    return images


def write_movie(images: Sequence[np.ndarray], stem: str | os.PathLike, fps: float = 12.0) -> tuple[str, str]:
    """Write images as ``stem.gif`` (looping) and ``stem.mp4`` (H.264), each atomically.

    Parameters
    ----------
    images : list of (H, W, 3) uint8 ndarray
        Frames of one size (even sizes for the MP4).
    stem : str or os.PathLike
        Output path without extension.
    fps : float
        Frames per second.

    Returns
    -------
    (gif path, mp4 path)
    """
    from .io._atomic import atomic_path

    iio = require("imageio.v3", "metadeform animate --movie", "pip install 'metadeform[render]'")
    require("imageio_ffmpeg", "metadeform animate --movie (MP4)", "pip install 'metadeform[render]'")
    if not images:
        raise InputError("images: expected at least one frame")
    if not fps > 0:
        raise InputError(f"fps: must be > 0, got {fps!r}")
    stack = np.stack([np.ascontiguousarray(im, dtype=np.uint8) for im in images])
    stem = os.fspath(stem)
    gif, mp4 = stem + ".gif", stem + ".mp4"
    with atomic_path(gif, suffix=".gif") as tmp:
        iio.imwrite(tmp, stack, extension=".gif", duration=1000.0 / fps, loop=0)
    with atomic_path(mp4, suffix=".mp4") as tmp:
        iio.imwrite(tmp, stack, extension=".mp4", plugin="FFMPEG", fps=fps, codec="libx264", macro_block_size=2)
    return gif, mp4
