"""Animations (``metadeform animate``): one deformed file per frame of a keyed spec, and a movie.

A keyed spec (see :mod:`metadeform.spec`: any numeric field of a constraint written
``{"keys": [[t0, v0], [t1, v1], ...], "interp": "linear" | "cubic"}``) is the spec at every time
t; frame k of N is the spec at t0 + k (t_last - t0) / (N - 1). Each frame deforms the input
through :func:`metadeform.process.deform_file` (streamed, every attribute of the file kept) into
``DIR/frame_0000.EXT``, ``DIR/frame_0001.EXT``, ...; with ``movie=True`` the frames are rendered
offscreen (:func:`metadeform.frames.render_frames`, one camera for all of them) into ``DIR/animation.gif`` and
``DIR/animation.mp4`` through imageio and the ffmpeg of the imageio-ffmpeg wheel.

>>> from metadeform.animate import animate                                           # doctest: +SKIP
>>> r = animate("data/fig8_cow_sphere_animation.json", "cow.obj", "out/fig8", frames=12, movie=True)
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from .errors import InputError, SpecError, require

__all__ = ["AnimationReport", "animate", "frame_specs"]


@dataclass
class AnimationReport:
    """What :func:`animate` wrote.

    Attributes
    ----------
    frames : list of str
        The frame files, in order.
    times : list of float
        The time of each frame (in the unit of the key times).
    points : int
        Points (vertices) per frame.
    moved : list of int
        Points moved in each frame.
    gif, mp4 : str or None
        The movie files (with ``movie``).
    seconds : float
    """

    frames: list[str] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    points: int = 0
    moved: list[int] = field(default_factory=list)
    gif: str | None = None
    mp4: str | None = None
    seconds: float = 0.0


def frame_specs(spec: Any, frames: int | None = None) -> tuple[list[float], list[dict], str | None]:
    """The times and plain specs of an animation's frames, and the folder its relative paths are
    resolved against.

    Parameters
    ----------
    spec : dict, str or os.PathLike
        A keyed spec (or an animation file of the older ``spec``/``offsets`` form), or its path.
    frames : int, optional
        Number of frames (default: one per key time).

    Returns
    -------
    (times, specs, base_dir)
    """
    from .spec import animation_times, load_animation, spec_dir

    times, specs = animation_times(load_animation(spec), frames)
    return times, specs, spec_dir(spec)


def _progress(enabled: bool | None, total: int) -> tuple[Callable[[str], None], Callable[[], None]]:
    """(advance, close) of a rich bar on a terminal; nothing when stdout is not one."""
    if enabled is None:
        enabled = sys.stdout.isatty()
    if not enabled:
        return (lambda _text: None), (lambda: None)
    require("rich", "metadeform animate's progress bar", "pip install 'metadeform[render]'")
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        transient=False,
    )
    bar.start()
    task = bar.add_task("frames", total=total)

    def advance(text: str) -> None:
        bar.update(task, advance=1, description=text)

    return advance, bar.stop


def animate(
    spec: Any,
    input: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    frames: int | None = None,
    ext: str | None = None,
    movie: bool = False,
    fps: float = 12.0,
    width: int = 480,
    height: int = 360,
    direction: Sequence[float] | None = None,
    progress: bool | None = None,
    threads: int | None = None,
    **deform_options: Any,
) -> AnimationReport:
    """Deform a file by every frame of a keyed spec: ``out_dir/frame_0000.EXT`` and so on.

    Parameters
    ----------
    spec : dict, str or os.PathLike
        The keyed spec (or its file).
    input : str or os.PathLike
        The file to deform (any format :func:`metadeform.process.deform_file` reads); never
        modified.
    out_dir : str or os.PathLike
        Output folder (created if missing).
    frames : int, optional
        Number of frames, >= 1, spread evenly from the first key time to the last (default: one
        per key time).
    ext : str, optional
        Extension of the frame files (default: the input's); another format converts.
    movie : bool
        Also render the frames into ``animation.gif`` and ``animation.mp4``.
    fps : float
        Frames per second of the movie.
    width, height : int
        Movie size in pixels (rounded up to even numbers, as H.264 needs).
    direction : (3,) array_like, optional
        View direction (from the model towards the camera); default :data:`metadeform.frames.VIEW_DIRECTION`.
    progress : bool, optional
        A progress bar; default: when stdout is a terminal.
    threads : int, optional
        Worker threads of the deformer.
    **deform_options
        Passed to :func:`metadeform.process.deform_file` (``check``, ``keep_normals``, ...).

    Returns
    -------
    AnimationReport

    Raises
    ------
    SpecError
        Naming the keyed value's spec path.
    MissingDependencyError
        With ``movie``, if Open3D or imageio (with imageio-ffmpeg) is missing.
    """
    from .deformer import Deformer
    from .process import deform_file
    from .spec import load_animation, parse_constraints, spec_base

    t_start = time.perf_counter()
    src = os.fspath(input)
    if not os.path.isfile(src):
        raise InputError(f"{src}: no such file")
    times, specs, base = frame_specs(spec, frames)
    if ext is None:
        ext = os.path.splitext(src)[1]
    ext = ext if ext.startswith(".") else "." + ext
    out = os.fspath(out_dir)
    if os.path.exists(out) and not os.path.isdir(out):
        raise InputError(f"{out}: not a directory")
    if movie:  # fail before any frame is written
        require("imageio", "metadeform animate --movie", "pip install 'metadeform[render]'")
        require("imageio_ffmpeg", "metadeform animate --movie (MP4)", "pip install 'metadeform[render]'")
        require("open3d", "metadeform animate --movie (rendering)", "pip install 'metadeform[render]'")
    parse_constraints(load_animation(spec), base_dir=base)  # every key value checked, errors name its key time
    deformers = []
    for k, (t, s) in enumerate(zip(times, specs)):  # every frame checked before any is written
        try:
            constraints = parse_constraints(s, base_dir=base)
            deformers.append(Deformer(constraints, threads=threads, mask=s.get("mask"), base=spec_base(s)))
        except SpecError as exc:
            raise SpecError(f"{exc} (in frame {k}, at t = {t:g})") from None
    os.makedirs(out, exist_ok=True)
    report = AnimationReport(times=list(times))
    advance, close = _progress(progress, len(specs))
    try:
        for k, d in enumerate(deformers):
            path = os.path.join(out, f"frame_{k:04d}{ext}")
            r = deform_file(d, src, path, **deform_options)
            report.frames.append(path)
            report.points = r.points
            report.moved.append(r.moved)
            advance(f"frame {k + 1}/{len(specs)}")
    finally:
        close()
    if movie:
        from . import io
        from .frames import render_frames, write_movie

        rest = io.read(src).points  # the surface colored by how far it moves
        images = render_frames(report.frames, deformers, rest=rest, width=width, height=height, direction=direction)
        report.gif, report.mp4 = write_movie(images, os.path.join(out, "animation"), fps=fps)
    report.seconds = time.perf_counter() - t_start
    return report
