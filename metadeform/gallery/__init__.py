"""The paper's figures, reproduced (``metadeform demo --all``): every experiment of Jin and Peng as
a picture that shows its effect, written to ``out/gallery/``.

Each figure deforms a model by a spec of ``data/`` (see ``data/README.md``) and renders it
offscreen (:mod:`metadeform.render`) from a camera chosen for the effect, with the constraint
(red), its region of influence (blue wireframe) and its offset (green arrow) drawn
(:mod:`metadeform.viz`):

==========================  ======================================================================
``fig1_slices.png``         section 3 / fig. 1: the field of a point constraint on a slice, for the
                            Euclidean, Manhattan, Chebyshev, blend (u = 0.5) and p-norm (p = 3)
                            metrics; top row the plane z = z_c, bottom row the cut normal to
                            (1, 1, 1) (hexagons for the Chebyshev and Manhattan balls)
``fig1_closeups.png``       the same constraints on the cow's right flank, the surface colored by
                            the fraction of the offset it moves
``fig2_wireframe.png``      fig. 2: the cow as a wireframe
``fig3_segment.png``        fig. 3: the segment along the back (before | after)
``fig4_teapot.png``         fig. 4: the Utah teapot (:mod:`metadeform.gallery.teapot`) and the two
                            plates at the lid and at the handle
``fig5_plate.png``          fig. 5: the plate at 45 degrees beside the head, seen from above
``fig6_sphere.png``         fig. 6: the sphere volume on the head and its influence sphere
``fig7_animation.*``        fig. 7: fig. 5's offset animated (PNG strip, GIF, MP4)
``fig8_morph.*``            fig. 8: fig. 6's offset animated ("3-D morphing")
``ext_bezier_plateau.png``  a Bezier potential with a plateau, its profile f(r) beside the mesh
``ext_anisotropic.png``     anisotropic radii: a ridge along the spine
``ext_blend.*``             the blend metric u = 0 .. 1 animated: the bump goes from round to square
==========================  ======================================================================

>>> from metadeform.gallery import run_gallery                      # doctest: +SKIP
>>> paths = run_gallery("out/gallery")                              # doctest: +SKIP
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..errors import InputError, require

__all__ = ["FIGURES", "run_gallery", "Settings", "before_after", "write_thumbnails"]

#: The figures, in order: name -> the specs of ``data/`` it uses.
FIGURES: dict[str, tuple[str, ...]] = {
    "fig1_slices": (
        "fig1_cow_point_euclidean",
        "fig1_cow_point_manhattan",
        "fig1_cow_point_chebyshev",
        "fig1_cow_point_blend",
        "fig1_cow_point_pnorm",
    ),
    "fig1_closeups": (
        "fig1_cow_point_euclidean",
        "fig1_cow_point_manhattan",
        "fig1_cow_point_chebyshev",
        "fig1_cow_point_blend",
        "fig1_cow_point_pnorm",
    ),
    "fig2_wireframe": (),
    "fig3_segment": ("fig3_cow_segment",),
    "fig4_teapot": ("fig4_teapot_polygons",),
    "fig5_plate": ("fig5_cow_polygon",),
    "fig6_sphere": ("fig6_cow_sphere",),
    "fig7_animation": ("fig7_cow_polygon_animation",),
    "fig8_morph": ("fig8_cow_sphere_animation",),
    "ext_bezier_plateau": ("ext_cow_bezier_plateau",),
    "ext_anisotropic": ("ext_cow_anisotropic",),
    "ext_blend": ("ext_cow_blend_animation",),
}

_METRIC_NAMES = {
    "fig1_cow_point_euclidean": "euclidean",
    "fig1_cow_point_manhattan": "manhattan",
    "fig1_cow_point_chebyshev": "chebyshev",
    "fig1_cow_point_blend": "blend u = 0.5",
    "fig1_cow_point_pnorm": "p-norm, p = 3",
}


class Settings:
    """Sizes of the gallery (the defaults make the README's pictures; tests use smaller ones).

    Parameters
    ----------
    width, height : int
        Pixels of one rendered panel.
    frames : int
        Frames of each animation.
    strip : int
        Frames shown in an animation's PNG strip.
    slice_size : int
        Pixels of one field slice (fig. 1).
    subdivide : int
        Midpoint subdivisions of the cow for the close-ups (each: 4x the triangles); the blend
        animation uses one when this is > 0.
    teapot_resolution : int
        Grid cells per Bezier patch of the teapot.
    fps : float
        Frames per second of the movies.
    """

    def __init__(
        self,
        width: int = 400,
        height: int = 300,
        frames: int = 16,
        strip: int = 5,
        slice_size: int = 200,
        subdivide: int = 2,
        teapot_resolution: int = 12,
        fps: float = 10.0,
    ):
        self.width, self.height = int(width), int(height)
        self.frames, self.strip = int(frames), int(strip)
        self.slice_size, self.subdivide = int(slice_size), int(subdivide)
        self.teapot_resolution, self.fps = int(teapot_resolution), float(fps)
        if min(self.width, self.height, self.frames, self.strip, self.slice_size, self.teapot_resolution) < 1:
            raise InputError("gallery settings: sizes and counts must be >= 1")


# -- helpers ------------------------------------------------------------------------------------
def _spec(name: str) -> str:
    from .. import examples

    return examples.path(name)


def _model(points: np.ndarray, faces: np.ndarray, colors: np.ndarray | None = None) -> Any:
    from ..viz import model_mesh

    return model_mesh(points, faces, colors)


def _focus(deformer: Any, points: np.ndarray, pad: float = 0.15) -> np.ndarray:
    """A box around what the constraints reach of the model (their influence bounds, clipped to
    the model's box), grown by ``pad`` of its size."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    b = deformer.bounds()
    blo, bhi = np.maximum(b[:, 0].min(axis=0), lo), np.minimum(b[:, 1].max(axis=0), hi)
    if (bhi <= blo).any():
        blo, bhi = lo, hi
    grow = pad * (bhi - blo).max()
    return np.stack([blo - grow, bhi + grow])


def before_after(
    points: np.ndarray,
    faces: np.ndarray,
    deformer: Any,
    width: int,
    height: int,
    direction: Sequence[float],
    up: Sequence[float] = (0.0, 1.0, 0.0),
    box: np.ndarray | None = None,
) -> np.ndarray:
    """A mesh before (with the constraint, its region of influence, its offset) | after (the
    constraint where it pulls space to; the surface colored by how far it moved, as a fraction of
    the largest offset), one camera framing ``box`` (default: the model before and after).

    Parameters
    ----------
    points : (N, 3) float ndarray
        The model's vertices, world units.
    faces : (F, 3) int ndarray
        Its triangles.
    deformer : Deformer
    width, height : int
        Pixels of each panel.
    direction, up : (3,) array_like
        View direction (from the model towards the camera) and the image's up.
    box : (2, 3) array_like, optional
        What the camera frames, [lo, hi] in world units.

    Returns
    -------
    (height, 2 width + 8, 3) uint8 ndarray
    """
    from .. import render, viz
    from ..frames import heat_colors, moved_spec

    moved = deformer(points)
    largest = max(float(np.linalg.norm(c.offset)) for c in deformer.constraints) or 1.0
    heat = heat_colors(np.linalg.norm(moved - points, axis=1) / largest)
    before = [_model(points, faces)] + viz.constraint_geometry(deformer)
    after = [_model(moved, faces, heat)] + viz.constraint_geometry(
        moved_spec(deformer), influence=False, offsets=False, solid=False
    )
    if box is None:
        both = np.vstack([points, moved])
        box = np.stack([both.min(axis=0), both.max(axis=0)])
    camera = render.camera_for(box, direction=direction, up=up)
    return render.render_before_after(before, after, camera=camera, width=width, height=height)


def _fine_cow(cow: Any, out: str, iterations: int) -> str:
    """The cow with each triangle split in four ``iterations`` times (midpoints: the same surface),
    written to ``out/cow_subdivided.obj``."""
    from .. import io

    m = _model(cow.points, cow.faces).subdivide_midpoint(number_of_iterations=iterations)
    path = os.path.join(out, "cow_subdivided.obj")
    io.write(io.Geometry(points=np.asarray(m.vertices), faces=np.asarray(m.triangles, dtype=np.int64)), path)
    return path


def _strip(images: Sequence[np.ndarray], count: int) -> np.ndarray:
    from .. import render

    pick = np.unique(np.round(np.linspace(0, len(images) - 1, min(count, len(images)))).astype(int))
    return render.side_by_side([images[k] for k in pick])


# -- the figures --------------------------------------------------------------------------------
def fig1_slices(out: str, s: Settings, **_: Any) -> dict[str, str]:
    from .. import render
    from ..spec import load_spec
    from .fields import grid, heatmap, label, slice_field

    panels = []
    for normal, cut in (((0.0, 0.0, 1.0), "z = z_c"), ((1.0, 1.0, 1.0), "normal (1, 1, 1)")):
        for name in FIGURES["fig1_slices"]:
            entry = load_spec(_spec(name))["constraints"][0]
            values, _samples = slice_field(entry, normal=normal, n=s.slice_size)
            panels.append(label(heatmap(values), f"{_METRIC_NAMES[name]}, {cut}", size=max(8, s.slice_size // 16)))
    path = os.path.join(out, "fig1_slices.png")
    render.write_png(grid(panels, cols=len(FIGURES["fig1_slices"])), path)
    return {"fig1_slices": path}


def fig1_closeups(out: str, s: Settings, cow: Any, **_: Any) -> dict[str, str]:
    from .. import render, viz
    from ..deformer import Deformer
    from ..frames import heat_colors
    from .fields import label

    require("open3d", "metadeform.gallery", "pip install 'metadeform[render]'")
    base = _model(cow.points, cow.faces)
    if s.subdivide > 0:
        base = base.subdivide_midpoint(number_of_iterations=s.subdivide)
    pts, faces = np.asarray(base.vertices), np.asarray(base.triangles)
    panels = []
    for name in FIGURES["fig1_closeups"]:
        d = Deformer.from_spec(_spec(name))
        c = d.to_spec()["constraints"][0]
        disp = d.displacement(pts)
        frac = np.linalg.norm(disp, axis=1) / np.linalg.norm(c["offset"])
        mesh = _model(pts + disp, faces, heat_colors(frac))
        center, radius = np.asarray(c["center"]), float(c["radius"])
        box = np.stack([center - 1.1 * radius, center + 1.1 * radius])
        cam = render.camera_for(box, direction=(-1.0, 0.3, 0.45), margin=0.75)
        geoms = [mesh] + viz.constraint_geometry(d)
        img = render.render_geometries(geoms, camera=cam, width=s.width, height=s.height)
        panels.append(label(img, _METRIC_NAMES[name], size=max(8, s.height // 20)))
    path = os.path.join(out, "fig1_closeups.png")
    render.write_png(render.side_by_side(panels), path)
    return {"fig1_closeups": path}


def fig2_wireframe(out: str, s: Settings, cow: Any, **_: Any) -> dict[str, str]:
    from .. import render

    o3d = require("open3d", "metadeform.gallery", "pip install 'metadeform[render]'")
    lines = o3d.geometry.LineSet.create_from_triangle_mesh(_model(cow.points, cow.faces))
    lines.paint_uniform_color([0.2, 0.2, 0.25])
    cam = render.camera_for([lines], direction=(-1.8, 0.55, 1.1), margin=0.7)
    path = os.path.join(out, "fig2_wireframe.png")
    render.write_png(render.render_geometries([lines], camera=cam, width=2 * s.width, height=2 * s.height), path)
    return {"fig2_wireframe": path}


def _pair(name: str, spec: str, direction: Sequence[float], up: Sequence[float] = (0.0, 1.0, 0.0)) -> Callable:
    def figure(out: str, s: Settings, cow: Any, teapot: Any = None, **_: Any) -> dict[str, str]:
        from .. import render
        from ..deformer import Deformer

        require("open3d", "metadeform.gallery", "pip install 'metadeform[render]'")
        model = teapot if spec.startswith("fig4") else cow
        d = Deformer.from_spec(_spec(spec))
        box = None if spec.startswith(("fig3", "fig4")) else _focus(d, np.vstack([model.points, d(model.points)]))
        path = os.path.join(out, f"{name}.png")
        render.write_png(before_after(model.points, model.faces, d, s.width, s.height, direction, up, box), path)
        return {name: path}

    figure.__name__ = name
    figure.__doc__ = f"{name}.png: {spec} before | after."
    return figure


def _animation(
    name: str, spec: str, direction: Sequence[float], up: Sequence[float] = (0.0, 1.0, 0.0), fine: bool = False
) -> Callable:
    def figure(out: str, s: Settings, cow: Any, cow_file: str, **_: Any) -> dict[str, str]:
        from .. import io, render
        from ..animate import animate, frame_specs
        from ..deformer import Deformer
        from ..frames import render_frames, write_movie

        require("open3d", "metadeform.gallery", "pip install 'metadeform[render]'")
        frames_dir = os.path.join(out, f"{name}_frames")
        if fine and s.subdivide > 0:  # the footprint's shape needs more vertices than the cow has
            cow_file = _fine_cow(cow, out, 1)
            cow = io.read(cow_file)
        report = animate(_spec(spec), cow_file, frames_dir, frames=s.frames, progress=False)
        specs = frame_specs(_spec(spec), s.frames)[1]
        box = _focus(Deformer.from_spec(specs[-1]), cow.points)
        images = render_frames(
            report.frames,
            specs,
            rest=cow.points,
            width=s.width,
            height=s.height,
            direction=direction,
            up=up,
            box=box,
            margin=0.75,
        )
        gif, mp4 = write_movie(images, os.path.join(out, name), fps=s.fps)
        png = os.path.join(out, f"{name}.png")
        render.write_png(_strip(images, s.strip), png)
        return {name: png, f"{name}.gif": gif, f"{name}.mp4": mp4}

    figure.__name__ = name
    figure.__doc__ = f"{name}: {spec} animated (PNG strip, GIF, MP4)."
    return figure


def ext_bezier_plateau(out: str, s: Settings, cow: Any, **_: Any) -> dict[str, str]:
    from .. import render
    from ..deformer import Deformer
    from ..spec import load_spec
    from .fields import profile_plot

    require("open3d", "metadeform.gallery", "pip install 'metadeform[render]'")
    spec = _spec("ext_cow_bezier_plateau")
    d = Deformer.from_spec(spec)
    pair = before_after(cow.points, cow.faces, d, s.width, s.height, direction=(-1.0, 0.15, 0.05))
    plot = profile_plot(load_spec(spec)["constraints"][0], width=max(120, int(0.9 * s.height)), height=s.height)
    path = os.path.join(out, "ext_bezier_plateau.png")
    render.write_png(render.side_by_side([pair, plot]), path)
    return {"ext_bezier_plateau": path}


_FUNCS: dict[str, Callable[..., dict[str, str]]] = {
    "fig1_slices": fig1_slices,
    "fig1_closeups": fig1_closeups,
    "fig2_wireframe": fig2_wireframe,
    "fig3_segment": _pair("fig3_segment", "fig3_cow_segment", (-1.0, 0.55, 0.35)),
    "fig4_teapot": _pair("fig4_teapot", "fig4_teapot_polygons", (0.25, 0.45, 1.0)),
    "fig5_plate": _pair("fig5_plate", "fig5_cow_polygon", (-0.3, 1.0, 0.3), up=(0.0, 0.0, 1.0)),
    "fig6_sphere": _pair("fig6_sphere", "fig6_cow_sphere", (-1.0, 0.15, 0.1)),
    "fig7_animation": _animation("fig7_animation", "fig7_cow_polygon_animation", (-0.3, 1.0, 0.3), (0.0, 0.0, 1.0)),
    "fig8_morph": _animation("fig8_morph", "fig8_cow_sphere_animation", (-1.0, 0.15, 0.1)),
    "ext_bezier_plateau": ext_bezier_plateau,
    "ext_anisotropic": _pair("ext_anisotropic", "ext_cow_anisotropic", (-1.0, 0.9, 0.3)),
    "ext_blend": _animation("ext_blend", "ext_cow_blend_animation", (-1.0, 0.3, 0.45), fine=True),
}


def run_gallery(
    out_dir: str | os.PathLike = "out/gallery",
    *,
    teapot: str | os.PathLike | None = None,
    figures: Sequence[str] | None = None,
    settings: Settings | None = None,
    log: Callable[[str], None] | None = None,
) -> dict[str, str]:
    """Reproduce the paper's figures (see the module docstring) into ``out_dir``.

    Parameters
    ----------
    out_dir : str or os.PathLike
        Output folder (created if missing); each file is written atomically.
    teapot : str or os.PathLike, optional
        A mesh file to use for figure 4 instead of the teapot tessellated from Newell's patches
        (y up, in the units of ``data/fig4_teapot_polygons.json``).
    figures : list of str, optional
        Names of :data:`FIGURES` to make (default: all).
    settings : Settings, optional
        Sizes (default: the README's).
    log : callable, optional
        Called with one line per figure made (name, seconds).

    Returns
    -------
    dict of str to str
        Name -> path of every file written (PNG, GIF, MP4, the teapot's OBJ).

    Raises
    ------
    InputError
        For an unknown figure name or an unreadable teapot mesh.
    MissingDependencyError
        If pymeshlab (the cow), Open3D (rendering), Pillow or imageio is missing.
    """
    from .. import io
    from ..models import cow_path
    from .teapot import write_teapot

    s = settings or Settings()
    names = list(FIGURES) if figures is None else list(figures)
    for n in names:
        if n not in FIGURES:
            raise InputError(f"figures: unknown figure {n!r}; one of {', '.join(FIGURES)}")
    out = os.fspath(out_dir)
    os.makedirs(out, exist_ok=True)
    cow_file = cow_path()
    cow = io.read(cow_file)
    paths: dict[str, str] = {}
    tea = None
    if "fig4_teapot" in names:
        if teapot is None:
            teapot = write_teapot(os.path.join(out, "teapot.obj"), resolution=s.teapot_resolution)
            paths["teapot.obj"] = os.fspath(teapot)
        tea = io.read(teapot)
        if tea.faces is None or not len(tea.faces):
            raise InputError(f"teapot: {os.fspath(teapot)}: expected a triangle mesh, found no faces")
    for n in names:
        t0 = time.perf_counter()
        made = _FUNCS[n](out, s, cow=cow, cow_file=cow_file, teapot=tea)
        paths.update(made)
        if log is not None:
            log(f"{n}: {', '.join(os.path.basename(p) for p in made.values())} ({time.perf_counter() - t0:.1f} s)")
    return paths


def write_thumbnails(paths: dict[str, str], out_dir: str | os.PathLike, max_width: int = 960) -> list[str]:
    """Copies of the gallery's PNG pictures at most ``max_width`` pixels wide (the README's
    ``docs/gallery/``), each written atomically.

    Parameters
    ----------
    paths : dict of str to str
        What :func:`run_gallery` returned.
    out_dir : str or os.PathLike
        Folder of the thumbnails (created if missing).
    max_width : int
        Pixels; wider pictures are scaled down (Lanczos), narrower ones copied as they are.

    Returns
    -------
    list of str
        The thumbnails written, ``<figure>.png``.
    """
    from ..io._atomic import atomic_path

    pil = require("PIL", "metadeform.gallery.write_thumbnails", "pip install 'metadeform[render]'")
    out = os.fspath(out_dir)
    os.makedirs(out, exist_ok=True)
    written = []
    for name, path in paths.items():
        if name not in FIGURES or not path.endswith(".png"):
            continue
        img = pil.Image.open(path).convert("RGB")
        if img.width > max_width:
            img = img.resize((max_width, round(img.height * max_width / img.width)), pil.Image.Resampling.LANCZOS)
        dst = os.path.join(out, f"{name}.png")
        with atomic_path(dst, suffix=".png") as tmp:
            img.save(tmp, format="PNG", optimize=True)
        written.append(dst)
    return written
