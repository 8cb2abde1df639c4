"""The paper's experiments on pymeshlab's sample cow (``make demo`` / ``metadeform demo``).

:func:`run_demo` reproduces figure 3 of Jin and Peng: a segment constraint along the cow's back,
moved up, pulls the back into a hump. It writes the deformed mesh and a before | after picture
(same camera; the constraint, its region of influence and its offset drawn on the left, the
constraint moved by its offset on the right). Other figures' specs are in the repository's
``data/`` folder (see ``data/README.md``); :func:`run_demo` takes any of them (the teapot's
deforms the Utah teapot of :mod:`metadeform.gallery.teapot`), :func:`run_animation` renders the
animated ones (keyed specs: figures 7 and 8) as a strip of frames, and :func:`run_all`
(``metadeform demo --all``) makes the whole gallery of :mod:`metadeform.gallery`.

The models (:data:`metadeform.models.MODELS`) are pymeshlab's sample cow and the Utah teapot;
the pictures are rendered by :mod:`metadeform.frames` and :func:`metadeform.gallery.before_after`.

>>> from metadeform.demo import run_demo                     # doctest: +SKIP
>>> run_demo("out")                                          # doctest: +SKIP
{'mesh': 'out/cow_fig3_deformed.obj', 'image': 'out/cow_fig3.png', 'spec': 'out/cow_fig3_spec.json'}
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from typing import Any

from .errors import FormatError, InputError, require
from .frames import VIEW_DIRECTION
from .models import MODELS, cow_path, model_path

__all__ = ["run_demo", "run_animation", "run_all"]


def _resolve_spec(spec: Any) -> tuple[dict, str]:
    """(spec dict, short name) from None (figure 3), a dict, a path, or an example name; a spec
    made for a model the demo does not have is refused."""
    from . import examples
    from .spec import load_spec

    if spec is None:
        spec = examples.path("fig3_cow_segment")
    if isinstance(spec, dict):
        doc, name = spec, "custom"
    else:
        path = os.fspath(spec)
        if not os.path.exists(path) and os.path.splitext(os.path.basename(path))[0] in examples.names():
            path = examples.path(os.path.splitext(os.path.basename(path))[0])
        base = os.path.splitext(os.path.basename(path))[0]
        name = base.split("_")[0] if base.startswith("fig") else base
        if base.startswith("fig1_"):
            name = "fig1_" + base.rsplit("_", 1)[-1]
        doc = load_spec(path)
    _check_model(doc)
    return doc, name


def _check_model(spec: dict) -> None:
    """Refuse a spec made for a model the demo does not have (``"model"``; the cow by default)."""
    model = spec.get("model", "cow")
    if model not in MODELS:
        raise InputError(
            f"spec.model: this spec is made for the {model!r} model, which the demo does not "
            f"have (it has: {', '.join(MODELS)}); deform your own {model} with "
            f"'metadeform deform SPEC {model}.ply -o out.ply'"
        )


def _write_json(obj: dict, path: str) -> None:
    from .io import atomic_output

    with atomic_output(path, "w") as f:
        json.dump(obj, f, indent=2)
        f.write("\n")


def run_demo(
    out_dir: str | os.PathLike = "out",
    spec: Any = None,
    *,
    name: str | None = None,
    width: int = 800,
    height: int = 600,
    direction: Sequence[float] = VIEW_DIRECTION,
    image: bool = True,
) -> dict:
    """Deform the cow with a spec (default: figure 3) and write the mesh and a before | after PNG.

    Parameters
    ----------
    out_dir : str or os.PathLike
        Output folder (created if missing).
    spec : dict, str or os.PathLike, optional
        Spec dict or file (``.json`` / ``.toml``), or the name of an example (e.g.
        ``"fig6_cow_sphere"``, see :mod:`metadeform.examples`). Default: figure 3
        (``fig3_cow_segment``). A spec whose ``"model"`` is not one of :data:`MODELS` is refused.
    name : str, optional
        Stem of the output files (default ``cow_<figure>``, e.g. ``cow_fig3``).
    width, height : int
        Size of each of the two panels in pixels.
    direction : (3,) array_like
        View direction (from the cow towards the camera).
    image : bool
        If False, skip rendering (writes the mesh and the spec only).

    Returns
    -------
    dict
        ``{"mesh": <name>_deformed.obj, "image": <name>.png, "spec": <name>_spec.json}`` (paths as
        str; no "image" when ``image`` is False).

    Raises
    ------
    MissingDependencyError
        If pymeshlab (for the cow) or Open3D (for the picture) is not installed.
    """
    from . import Deformer, io

    if image:  # fail before anything is written
        require("open3d", "the metadeform demo (rendering)", "pip install 'metadeform[render]'")
    spec_dict, fig = _resolve_spec(spec)
    model = spec_dict.get("model", "cow")
    stem = name or f"{model}_{fig}"
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    src = model_path(model, out_dir)

    deformer = Deformer.from_spec(spec_dict)
    geom = io.read(src)
    if geom.faces is None:
        raise FormatError(f"{src}: expected a triangle mesh, found no faces")
    moved = deformer(geom.points)
    normals = None
    if geom.normals is not None:
        normals = deformer.transform_normals(geom.points, geom.normals)
    paths = {"mesh": os.path.join(out_dir, f"{stem}_deformed.obj")}
    io.write(geom.with_points(moved, normals), paths["mesh"])
    paths["spec"] = os.path.join(out_dir, f"{stem}_spec.json")
    _write_json(deformer.to_spec(), paths["spec"])

    if image:
        from . import render
        from .gallery import before_after

        paths["image"] = os.path.join(out_dir, f"{stem}.png")
        render.write_png(before_after(geom.points, geom.faces, deformer, width, height, direction), paths["image"])
    return {k: paths[k] for k in ("mesh", "image", "spec") if k in paths}


def run_animation(
    animation: Any,
    out_dir: str | os.PathLike = "out",
    *,
    name: str | None = None,
    width: int = 400,
    height: int = 300,
    direction: Sequence[float] = VIEW_DIRECTION,
) -> dict:
    """Render an animated figure (7 or 8): one deformed cow per offset, as OBJ files and a PNG strip.

    Parameters
    ----------
    animation : dict, str or os.PathLike
        An animation description (``data/fig7_cow_polygon_animation.json``, see
        :func:`metadeform.spec.animation_frames`), or the name of such an example.
    out_dir : str or os.PathLike
        Output folder (created if missing).
    name : str, optional
        Stem of the output files (default ``cow_<figure>``).
    width, height : int
        Size of each frame in pixels.
    direction : (3,) array_like
        View direction (from the cow towards the camera).

    Returns
    -------
    dict
        ``{"frames": [obj paths], "image": strip png}``.
    """
    from . import Deformer, examples, io, render
    from .frames import render_frames
    from .spec import animation_frames

    require("open3d", "metadeform.demo.run_animation (rendering)", "pip install 'metadeform[render]'")
    fig = "animation"
    if not isinstance(animation, dict):
        path = os.fspath(animation)
        stem0 = os.path.splitext(os.path.basename(path))[0]
        if not os.path.exists(path) and stem0 in examples.names():
            path = examples.path(stem0)
        animation, fig = path, os.path.basename(path).split("_")[0]
    specs = animation_frames(animation)
    for spec in specs:
        _check_model(spec)
    stem = name or f"cow_{fig}"
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    geom = io.read(cow_path())
    frames, moved = [], []
    for k, spec in enumerate(specs):
        pts = Deformer.from_spec(spec)(geom.points)
        p = os.path.join(out_dir, f"{stem}_frame{k:02d}.obj")
        io.write(geom.with_points(pts), p)
        frames.append(p)
        moved.append(pts)
    images = render_frames(
        moved, specs, faces=geom.faces, rest=geom.points, width=width, height=height, direction=direction
    )
    strip = os.path.join(out_dir, f"{stem}.png")
    render.write_png(render.side_by_side(images), strip)
    return {"frames": frames, "image": strip}


def run_all(
    out_dir: str | os.PathLike = "out/gallery",
    *,
    teapot: str | os.PathLike | None = None,
    figures: Sequence[str] | None = None,
    settings: Any = None,
    log: Any = None,
) -> dict[str, str]:
    """The whole gallery of the paper's figures (``metadeform demo --all``); see
    :func:`metadeform.gallery.run_gallery`."""
    from .gallery import run_gallery

    return run_gallery(out_dir, teapot=teapot, figures=figures, settings=settings, log=log)
