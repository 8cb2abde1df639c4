"""The paper's experiments on pymeshlab's sample cow (``make demo`` / ``metadeform demo``).

:func:`run_demo` reproduces figure 3 of Jin and Peng: a segment constraint along the cow's back,
moved up, pulls the back into a hump. It writes the deformed mesh and a before | after picture
(same camera; the constraint, its region of influence and its offset drawn on the left, the
constraint moved by its offset on the right). Other figures' specs are in the repository's
``data/`` folder (see ``data/README.md``); :func:`run_demo` takes any of them, and
:func:`run_animation` renders the animated ones (figures 7 and 8) as a strip of frames.

The cow is ``pymeshlab/tests/sample_meshes/cow.obj`` of the installed pymeshlab (2904 vertices,
5804 triangles; y is up, the head points to +z, the cow's right side is -x).

>>> from metadeform.demo import run_demo                     # doctest: +SKIP
>>> run_demo("out")                                          # doctest: +SKIP
{'mesh': 'out/cow_fig3_deformed.obj', 'image': 'out/cow_fig3.png', 'spec': 'out/cow_fig3_spec.json'}
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import sys
from typing import Any, Sequence

import numpy as np

from .errors import FormatError, InputError, require

__all__ = ["FIG3_SPEC", "cow_path", "data_dir", "run_demo", "run_animation", "main"]

#: Figure 3's spec (a copy of ``data/fig3_cow_segment.json``, used when the data folder is not
#: next to the package). Coordinates are absolute, for pymeshlab's cow.obj (world units).
FIG3_SPEC = {
    "constraints": [
        {
            "kind": "segment",
            "start": [0.0045, 0.29, -0.5],
            "end": [0.0045, 0.29, 0.15],
            "radius": 0.35,
            "offset": [0.0, 0.2, 0.0],
            "potential": "wyvill",
            "plateau": 0.0,
            "metric": "euclidean",
        }
    ]
}

#: Default view: from the cow's right (-x), a little from the front (+z) and above (+y).
VIEW_DIRECTION = (-1.8, 0.55, 1.1)


def cow_path() -> str:
    """Path of the cow mesh shipped with the installed pymeshlab.

    Raises
    ------
    MissingDependencyError
        If pymeshlab is not installed.
    FormatError
        If the installed pymeshlab has no ``tests/sample_meshes/cow.obj``.
    """
    pymeshlab = require("pymeshlab", "the metadeform demo (it uses pymeshlab's sample cow)",
                        "pip install pymeshlab")
    path = os.path.join(os.path.dirname(pymeshlab.__file__), "tests", "sample_meshes", "cow.obj")
    if not os.path.isfile(path):
        raise FormatError(f"{path}: no such file; this pymeshlab ({getattr(pymeshlab, '__version__', '?')}) "
                          "does not ship the sample cow")
    return path


def data_dir() -> str | None:
    """The repository's ``data/`` folder with the figures' specs, or None if it is not there.

    Looked for in ``$METADEFORM_DATA``, next to the package (a source checkout) and in the current
    directory (``make demo`` runs in the repository root).
    """
    here = os.path.dirname(os.path.abspath(__file__))
    for cand in (os.environ.get("METADEFORM_DATA"), os.path.join(here, "data"),
                 os.path.join(os.path.dirname(here), "data"), os.path.join(os.getcwd(), "data")):
        if cand and os.path.isfile(os.path.join(cand, "fig3_cow_segment.json")):
            return cand
    return None


def _resolve_spec(spec: Any) -> tuple[dict, str]:
    """(spec dict, short name) from None (figure 3), a dict, a path, or a data file name."""
    from .spec import load_spec

    if spec is None:
        d = data_dir()
        if d is not None:
            return load_spec(os.path.join(d, "fig3_cow_segment.json")), "fig3"
        return copy.deepcopy(FIG3_SPEC), "fig3"
    if isinstance(spec, dict):
        return spec, "custom"
    path = os.fspath(spec)
    if not os.path.exists(path) and data_dir() is not None:
        for cand in (path, path + ".json"):
            full = os.path.join(data_dir(), cand)
            if os.path.isfile(full):
                path = full
                break
    base = os.path.splitext(os.path.basename(path))[0]
    name = base.split("_")[0] if base.startswith("fig") else base
    if base.startswith("fig1_"):
        name = "fig1_" + base.rsplit("_", 1)[-1]
    return load_spec(path), name


def _mesh(o3d, points: np.ndarray, faces: np.ndarray):
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)),
                                  o3d.utility.Vector3iVector(np.asarray(faces, dtype=np.int32)))
    m.compute_vertex_normals()
    return m


def _moved_spec(deformer) -> dict:
    """The spec with every constraint translated by its offset (where it pulls space to)."""
    spec = deformer.to_spec()
    for c in spec["constraints"]:
        off = np.asarray(c["offset"], dtype=np.float64)
        for key in ("center", "start", "end"):
            if key in c:
                c[key] = (np.asarray(c[key]) + off).tolist()
        for key in ("points", "control_points", "vertices"):
            if key in c:
                c[key] = (np.asarray(c[key]) + off).tolist()
    return spec


def _write_json(obj: dict, path: str) -> None:
    from .io import atomic_output

    with atomic_output(path, "w") as f:
        json.dump(obj, f, indent=2)
        f.write("\n")


def run_demo(out_dir: str | os.PathLike = "out", spec: Any = None, *, name: str | None = None,
             width: int = 800, height: int = 600, direction: Sequence[float] = VIEW_DIRECTION,
             image: bool = True) -> dict:
    """Deform the cow with a spec (default: figure 3) and write the mesh and a before | after PNG.

    Parameters
    ----------
    out_dir : str or os.PathLike
        Output folder (created if missing).
    spec : dict, str or os.PathLike, optional
        Spec dict or file (``.json`` / ``.toml``), or the name of a file in ``data/`` (e.g.
        ``"fig6_cow_sphere"``). Default: figure 3 (``data/fig3_cow_segment.json``).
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

    o3d = require("open3d", "the metadeform demo (rendering)", "pip install open3d") if image else None
    src = cow_path()
    spec_dict, fig = _resolve_spec(spec)
    stem = name or f"cow_{fig}"
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)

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
        from . import render, viz

        before = [_mesh(o3d, geom.points, geom.faces)] + viz.constraint_geometry(deformer)
        after = [_mesh(o3d, moved, geom.faces)] + viz.constraint_geometry(
            _moved_spec(deformer), influence=False, offsets=False, solid=False)
        camera = render.camera_for([before[0], after[0]], direction=direction)
        paths["image"] = os.path.join(out_dir, f"{stem}.png")
        render.render_before_after(before, after, paths["image"], camera=camera, width=width, height=height)
    return {k: paths[k] for k in ("mesh", "image", "spec") if k in paths}


def run_animation(animation: Any, out_dir: str | os.PathLike = "out", *, name: str | None = None,
                  width: int = 400, height: int = 300, direction: Sequence[float] = VIEW_DIRECTION) -> dict:
    """Render an animated figure (7 or 8): one deformed cow per offset, as OBJ files and a PNG strip.

    Parameters
    ----------
    animation : dict, str or os.PathLike
        An animation description (``data/fig7_cow_polygon_animation.json``): ``{"spec": <spec
        file, relative to the description, or a spec dict>, "constraint": <index>, "offsets":
        [[dx, dy, dz], ...]}``, or the name of such a file in ``data/``.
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
    from . import Deformer, io, render, viz

    o3d = require("open3d", "metadeform.demo.run_animation (rendering)", "pip install open3d")
    base_dir = "."
    fig = "animation"
    if not isinstance(animation, dict):
        path = os.fspath(animation)
        if not os.path.exists(path) and data_dir() is not None:
            for cand in (path, path + ".json"):
                if os.path.isfile(os.path.join(data_dir(), cand)):
                    path = os.path.join(data_dir(), cand)
                    break
        try:
            with open(path, encoding="utf-8") as f:
                animation = json.load(f)
        except (OSError, ValueError) as exc:
            raise FormatError(f"{path}: cannot read the animation description: {exc}") from None
        base_dir = os.path.dirname(os.path.abspath(path))
        fig = os.path.basename(path).split("_")[0]
    for key in ("spec", "offsets"):
        if key not in animation:
            raise InputError(f"animation.{key}: is required")
    spec_src = animation["spec"]
    if isinstance(spec_src, str) and not os.path.isabs(spec_src):
        spec_src = os.path.join(base_dir, spec_src)
    from .spec import load_spec

    spec = copy.deepcopy(load_spec(spec_src))
    index = int(animation.get("constraint", 0))
    if not 0 <= index < len(spec["constraints"]):
        raise InputError(f"animation.constraint: expected 0..{len(spec['constraints']) - 1}, got {index}")
    stem = name or f"cow_{fig}"
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    geom = io.read(cow_path())
    frames, meshes, overlays = [], [], []
    for k, off in enumerate(animation["offsets"]):
        spec["constraints"][index]["offset"] = [float(x) for x in off]
        d = Deformer.from_spec(spec)
        moved = d(geom.points)
        p = os.path.join(out_dir, f"{stem}_frame{k:02d}.obj")
        io.write(geom.with_points(moved), p)
        frames.append(p)
        meshes.append(_mesh(o3d, moved, geom.faces))
        overlays.append(viz.constraint_geometry(_moved_spec(d), influence=k == 0, offsets=False, solid=False))
    camera = render.camera_for(meshes, direction=direction)
    images = [render.render_geometries([m] + ov, camera=camera, width=width, height=height)
              for m, ov in zip(meshes, overlays)]
    strip = os.path.join(out_dir, f"{stem}.png")
    render.write_png(render.side_by_side(images), strip)
    return {"frames": frames, "image": strip}


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m metadeform.demo [--out DIR] [--spec SPEC] [--animation FILE]``."""
    ap = argparse.ArgumentParser(prog="python -m metadeform.demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="out", help="output folder (default: ./out)")
    ap.add_argument("--spec", default=None, help="spec file or data/ name (default: figure 3)")
    ap.add_argument("--animation", default=None, help="animation description (figures 7, 8)")
    args = ap.parse_args(argv)
    if args.animation:
        paths = run_animation(args.animation, out_dir=args.out)
    else:
        paths = run_demo(out_dir=args.out, spec=args.spec)
    for key, value in paths.items():
        print(f"{key}: {value}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
