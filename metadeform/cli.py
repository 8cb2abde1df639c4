"""The ``metadeform`` command line: argument parsing and printing only.

Every subcommand is defined here and calls the library; heavy modules (Open3D, pymeshlab, the
OpenVDB tools) are imported by the command that needs them. Every user error (a bad spec, a broken
or missing file, bad arguments) prints one line on stderr, ``metadeform: error: ...``, and exits
with status 2, leaving no output file behind.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import warnings
from collections.abc import Callable
from typing import Any

from . import _signals
from .errors import InputError, MetadeformError, MetadeformWarning

__all__ = ["main", "build_parser"]


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> Any:  # one line, exit 2
        # "metadeform deform" -> "deform: ..."; the main parser adds nothing ("metadeform: error:"
        # is printed once, by main)
        where = self.prog.split(" ", 1)[1] + ": " if " " in self.prog else ""
        raise _UsageError(f"{where}{message} (see --help)")


class _Version(argparse.Action):
    """--version: one line, unwrapped (argparse's version action wraps it to the terminal)."""

    def __init__(self, option_strings: list[str], dest: str = argparse.SUPPRESS, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, *args: Any) -> None:
        print(f"metadeform {_version()}")
        parser.exit()


# -- commands ---------------------------------------------------------------------------------
def _cmd_deform(args: argparse.Namespace) -> int:
    from .deformer import Deformer
    from .process import deform_file
    from .spec import load_spec

    deformer = Deformer.from_spec(args.spec, threads=args.threads)
    r = deform_file(
        deformer,
        args.input,
        args.output,
        columns=args.columns,
        drop_attributes=args.drop_attributes,
        in_place=args.in_place,
        keep_normals=args.keep_normals,
        check=args.check,
        fail_on_fold=args.fail_on_fold,
        crs=load_spec(args.spec).get("crs"),
        file_crs=args.crs,
        format=args.format,
    )
    if not args.quiet:
        extra = f", {r.nonfinite} not finite" if r.nonfinite else ""
        folds = f"; min det J {r.min_det:.3g}, {r.folded} folded" if r.min_det is not None else ""
        shy = r.displaced - r.moved  # displaced by less than the file's coordinate step (LAS scale)
        below = f" ({r.displaced} displaced, {shy} of them by less than the file's coordinate step)" if shy else ""
        by = f"{len(deformer)} constraints" + (" and a base" if deformer.base is not None else "")
        print(f"{args.output}: {r.points} points, {r.moved} moved by {by}{below}{extra}{folds}")
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    from .deformer import Deformer

    kinds: dict[str, int] = {}
    d = Deformer.from_spec(args.spec)
    for c in d.constraints:  # the core checks geometry (degeneracy)
        kinds[c.kind] = kinds.get(c.kind, 0) + 1
    summary = ", ".join(f"{n} {k}" for k, n in kinds.items()) or "no constraints"
    if d.base is not None:
        summary += ", a base"
    print(f"{args.spec}: valid ({summary})")
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from .info import describe_all, text

    failed = shown = 0
    for r in describe_all(args.files):
        if isinstance(r, Exception):  # one line per bad file; the others are still described
            print(f"metadeform: error: {r}", file=sys.stderr, flush=True)
            failed += 1
        elif args.json:
            print(json.dumps(r, allow_nan=False), flush=True)
        else:
            print(("\n" if shown else "") + text(r), flush=True)
            shown += 1
    return 2 if failed else 0


def _cmd_solve(args: argparse.Namespace) -> int:
    from .solved import solve_spec
    from .specfile import write_spec

    spec, report = solve_spec(args.spec, samples=args.samples, max_condition=args.max_condition)
    write_spec(spec, args.output)
    print(f"{args.output}: {report.summary()}")
    return 0


def _cmd_fit(args: argparse.Namespace) -> int:
    import numpy as np

    from .fit import check_bounds, fit_landmarks, landmarks_crs
    from .io import read
    from .io.landmarks import load_landmarks
    from .io.residuals import write_residuals
    from .io.stored import coordinate_step, stored_coordinates
    from .specfile import write_spec

    lm = load_landmarks(args.landmarks, args.target)
    radius = args.radius if args.radius == "auto" else _positive(args.radius, "--radius")
    lm, spec_crs = landmarks_crs(lm, args.crs, args.check_on)
    scan = read(args.check_on) if args.check_on else None
    fit = fit_landmarks(
        lm.source,
        lm.target,
        radius=radius,
        potential=args.potential,
        base=args.base,
        axes=args.axes,
        check_on=None if scan is None else scan.points,
        max_condition=args.max_condition,
    )
    stages: dict[str, Any] = {"before": np.asarray(fit.before), "after": np.asarray(fit.after)}
    if scan is not None:
        check_bounds(lm.source, scan.points, fit.radius, args.check_on)
        stages["stored"] = stored_coordinates(fit.after + lm.target, scan) - lm.target
    if fit.leave_one_out is not None:
        stages["leave_one_out"] = fit.leave_one_out
    spec = dict(fit.spec, crs=spec_crs) if spec_crs is not None else fit.spec
    if args.report:
        write_residuals(args.report, lm.names, stages)
    write_spec(spec, args.output)
    chosen = ""
    if fit.base_errors:
        chosen = (
            " (auto; leave-one-out RMS of the base: "
            + ", ".join(f"{k} {v:.3g}" for k, v in fit.base_errors.items())
            + ")"
        )
    heights = ", heights only" if args.axes == "z" else ""
    print(
        f"{args.output}: {len(lm)} landmarks, base {fit.base}{chosen}{heights}, radius {fit.radius:.6g}, "
        f"{fit.solve.method}, condition number {fit.solve.condition:.3g}, worst residual {fit.solve.residual:.3g}, "
        f"min det J {fit.min_det:.3g}"
    )
    for stage, err in stages.items():  # heights only: the vertical error (the horizontal is left as it is)
        d = np.abs(err[:, 2]) if args.axes == "z" else np.linalg.norm(err, axis=1)
        if stage == "before" or not np.isfinite(d).any():
            continue
        k = int(np.nanargmax(d))
        step = f" ({coordinate_step(scan)})" if stage == "stored" else ""
        rms = float(np.sqrt(np.nanmean(d**2)))
        what = "|dz|" if args.axes == "z" else "|d|"
        print(f"  {stage.replace('_', '-')}{step}: {what} RMS {rms:.3g}, max {d[k]:.3g} at {lm.names[k]}")
    return 0


def _positive(text: str, name: str) -> float:
    from ._arrays import as_positive

    try:
        value = float(text)
    except ValueError:
        raise InputError(f"{name}: expected a number > 0 or 'auto', got {text!r}") from None
    return as_positive(value, name)


def _cmd_schema(args: argparse.Namespace) -> int:
    from .spec import schema

    print(json.dumps(schema(), indent=2))
    return 0


def _cmd_examples(args: argparse.Namespace) -> int:
    from . import examples

    if args.output:
        for p in examples.copy_to(args.output):
            print(p)
        return 0
    for name in examples.names():
        print(f"{name}: {examples.describe(name)}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run_all, run_animation, run_demo

    if args.all:
        figures = args.figures.split(",") if args.figures else None
        out = args.out or os.path.join("out", "gallery")
        paths = run_all(out, teapot=args.teapot, figures=figures, log=print)
        print(f"{out}: {len(paths)} files")
        if args.thumbnails:
            from .gallery import write_thumbnails

            print(f"{args.thumbnails}: {len(write_thumbnails(paths, args.thumbnails))} thumbnails")
        return 0
    if args.animation:
        paths = run_animation(args.animation, out_dir=args.out or "out")
    else:
        paths = run_demo(out_dir=args.out or "out", spec=args.spec, image=not args.no_image)
    for name, path in paths.items():
        print(f"{name}: {path}")
    return 0


def _cmd_animate(args: argparse.Namespace) -> int:
    from .animate import animate

    r = animate(
        args.spec,
        args.input,
        args.output,
        frames=args.frames,
        ext=args.format,
        movie=args.movie,
        fps=args.fps,
        width=args.width,
        height=args.height,
        threads=args.threads,
        progress=False if args.quiet else None,
    )
    if not args.quiet:
        span = f"t = {r.times[0]:g} .. {r.times[-1]:g}"
        print(f"{args.output}: {len(r.frames)} frames ({span}), {r.points} points each")
        for path in (r.gif, r.mp4):
            if path:
                print(path)
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from .bench import run_bench

    run_bench(
        sizes=args.sizes,
        repeat=args.repeat,
        sections=args.only,
        out=sys.stdout,
        json_path=args.json,
        work_dir=args.work_dir,
    )
    return 0


def _point_count(text: str) -> int:
    try:
        n = float(text)
    except ValueError:
        n = float("nan")
    if not (n >= 1 and n == int(n)):
        raise argparse.ArgumentTypeError(f"expected a point count >= 1 (e.g. 1e6), got {text!r}")
    return int(n)


def _cmd_edit(args: argparse.Namespace) -> int:
    from .edit import serve

    serve(
        args.input,
        spec=args.spec,
        output=args.output,
        host=args.host,
        port=args.port,
        open_browser=not args.no_browser,
        max_points=args.max_points,
        up=args.up,
        landmarks=args.landmarks,
    )
    print("metadeform edit: stopped")  # Ctrl-C or SIGTERM: the editor's normal end, its saves kept
    return 0


def _cmd_mlx(args: argparse.Namespace) -> int:
    from .mlx import mlx_matrix, mlx_passes, release, write_mlx

    row = release(args.meshlab)  # "auto" is resolved once, here
    version = row.version if args.meshlab in (None, "auto") else args.meshlab
    out = write_mlx(args.spec, args.output, meshlab=version, selected_only=args.selected_only)
    passes, _ = mlx_passes(args.spec)
    filters = len(passes) + 1 + (mlx_matrix(args.spec, selected_only=args.selected_only) is not None)
    only = ", selected vertices only" if args.selected_only else ""
    print(f"wrote {out} ({filters} filters, for MeshLab {version}{only})")
    return 0


def _cmd_bake(args: argparse.Namespace) -> int:
    from .vdb import write_grids
    from .vdb.bake_spec import bake_spec

    out_dir = os.path.dirname(os.path.abspath(args.output))
    if not os.path.isdir(out_dir):
        raise InputError(f"{args.output}: cannot write: no such directory {out_dir}")
    if args.voxel_size is not None and not args.voxel_size > 0:
        raise InputError(f"--voxel-size: must be > 0, got {args.voxel_size}")

    def baked(i: int, c: Any, g: Any, seconds: float) -> None:
        print(f"constraints[{i}]: {c.kind} baked in {seconds:.2f} s: {g}")

    grids = bake_spec(args.spec, voxel_size=args.voxel_size, on_baked=baked)
    write_grids(args.output, grids, {"metadeform_spec": os.path.basename(args.spec)})
    print(f"wrote {len(grids)} grid(s) to {args.output}")
    return 0


def _cmd_deform_volume(args: argparse.Namespace) -> int:
    from .vdb import deform_vdb

    reports = deform_vdb(
        args.spec,
        args.input,
        args.output,
        tol=args.tol,
        max_iter=args.max_iter,
        on_fold="error" if args.fail_on_fold else "count",
    )
    for r in reports:
        print(
            f"{r['name']}: {r['voxels']} voxels, folded {r['folded']}, "
            f"max {r['max_iterations']} Newton steps, {r['seconds']:.2f} s"
        )
    print(f"wrote {args.output}")
    return 0


def _cmd_batch(args: argparse.Namespace) -> int:
    from .batch import DEFAULT_SPLIT, REPORT_NAME, run

    try:
        rows = run(
            args.spec,
            args.inputs,
            args.output,
            jobs=args.jobs,
            scheduler=args.scheduler,
            resume=args.resume,
            progress=not args.quiet,
            recursive=args.recursive,
            format=args.format,
            check=args.check,
            keep_normals=args.keep_normals,
            drop_attributes=args.drop_attributes,
            columns=args.columns,
            threads=args.threads,
            split=DEFAULT_SPLIT if args.split is None else args.split,
            crs=args.crs,
        )
    except BaseException:  # a signal (whatever a library made of it): the batch has written its report
        signum = _signals.received()
        if signum is None:
            raise
        report = os.path.join(args.output, REPORT_NAME)
        done = f"the finished ones are in {report} (run again with --resume to finish)"
        print(
            f"metadeform: interrupted by signal {signum}; the files in flight were abandoned, "
            f"{done if '://' in report or os.path.exists(report) else 'no file was finished'}",
            file=sys.stderr,
        )
        return 128 + signum
    failed = [r for r in rows if r["status"] == "failed"]
    if args.quiet:
        for r in failed:
            print(f"metadeform: error: {r['error']}", file=sys.stderr)
    return 1 if failed else 0


# -- parser -----------------------------------------------------------------------------------
_CRS_HELP = (
    "the CRS of the input coordinates (any pyproj input: EPSG:32615, EPSG:6588+6360, WKT), for {what} "
    "(PLY, PCD, E57, text); overrides the CRS a LAS/LAZ/COPC file records. With a spec's crs, "
    "the points are transformed into it, deformed, and back"
)


def _sizes(text: str) -> list[int]:
    try:
        sizes = [int(float(x)) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated point counts (e.g. 1e6,1e7), got {text!r}"
        ) from None
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"point counts must be >= 1, got {text!r}")
    return sizes


def _command(
    sub: Any, name: str, func: Callable[[argparse.Namespace], int], help: str, description: str | None = None
) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help=help, description=description or help)
    p.set_defaults(func=func)
    return p


def build_parser() -> argparse.ArgumentParser:
    """The ``metadeform`` argument parser with every subcommand."""
    parser = _Parser(
        prog="metadeform",
        description=(
            "Constrained space deformation by generalized metaballs: every point P moves to "
            "P + sum_i offset_i f(r(P, C_i), radius_i)."
        ),
    )
    parser.add_argument("--version", action=_Version, help="show the version and the core's kernels, then exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    p = _command(
        sub,
        "deform",
        _cmd_deform,
        "deform a point cloud or mesh file (.npy, .xyz, .txt, .pts, .ply, .obj)",
        "Deform the vertices of INPUT by SPEC and write OUTPUT, keeping every other attribute "
        "of the file; normals are carried by the Jacobian.",
    )
    p.add_argument("spec", metavar="SPEC", help="spec file (.json or .toml)")
    p.add_argument("input", metavar="INPUT", help="input file (never modified)")
    p.add_argument("-o", "--output", required=True, metavar="OUTPUT", help="output file (written atomically)")
    p.add_argument(
        "--format", default=None, metavar="NAME", help="OUTPUT's format by name, e.g. copc (default: its extension's)"
    )
    p.add_argument("--threads", type=int, default=None, help="worker threads (default: all cores)")
    p.add_argument("--keep-normals", action="store_true", help="do not transform the normals")
    p.add_argument("--in-place", action="store_true", help="allow OUTPUT to be INPUT (replaced atomically)")
    p.add_argument(
        "--drop-attributes",
        action="store_true",
        help="in a conversion, drop (with a warning) what OUTPUT's format cannot hold instead of refusing",
    )
    p.add_argument(
        "--columns",
        default=None,
        metavar="x,y,z,...",
        help="text input: the column names (nx,ny,nz are normals; others become attributes)",
    )
    p.add_argument("--crs", default=None, metavar="CRS", help=_CRS_HELP.format(what="an input that records none"))
    p.add_argument("--check", action="store_true", help="report the smallest det J and the folded points")
    p.add_argument(
        "--fail-on-fold",
        action="store_true",
        help="exit 2 (nothing written) where the deformation folds space (det J <= 0)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")

    p = _command(sub, "validate", _cmd_validate, "check a spec file", "Check SPEC; print a summary or the first error.")
    p.add_argument("spec", metavar="SPEC")

    p = _command(
        sub,
        "info",
        _cmd_info,
        "what a scan file holds: format, points, bounds, CRS and units, attributes, header",
        "Print what each FILE holds: format and version, point count, bounds, coordinate reference "
        "system and units, every attribute with its type, and the format's header (LAS scales, "
        "offsets and VLRs; PLY elements and comments; PCD fields; E57 scans and images). Reads "
        "headers where the format allows. A file that cannot be read is one line on stderr; the "
        "others are still described, and the exit status is 2.",
    )
    p.add_argument("files", nargs="+", metavar="FILE", help="point cloud, mesh or scan files")
    p.add_argument("--json", action="store_true", help="one JSON object per file and line (JSON Lines)")

    _command(sub, "schema", _cmd_schema, "print the JSON Schema of the spec format")

    p = _command(
        sub,
        "solve",
        _cmd_solve,
        "solve a spec's offsets so that every constraint moves its own points exactly",
        "Find the effective offsets with which each constraint's own points move by exactly its offset "
        "(point constraints: a K x K solve; other kinds: least squares over samples) and write SPEC "
        "with them to OUTPUT (a plain spec, usable by every client); print the condition number and "
        "the worst residual.",
    )
    p.add_argument("spec", metavar="SPEC", help="spec file (.json or .toml)")
    p.add_argument(
        "-o", "--output", required=True, metavar="OUTPUT", help="solved spec (.json or .toml, written atomically)"
    )
    p.add_argument("--samples", type=int, default=16, help="samples per edge or axis of non-point constraints")
    p.add_argument(
        "--max-condition", type=float, default=1e12, help="refuse a system worse conditioned than this (1e12)"
    )

    p = _command(
        sub,
        "fit",
        _cmd_fit,
        "fit a warp that moves landmarks exactly onto their targets",
        "Write a spec of point constraints (solved offsets) that moves each source landmark of LANDMARKS "
        "exactly onto its target; use it with deform and batch. Warns where the warp folds (det J <= 0).",
    )
    p.add_argument(
        "landmarks",
        metavar="LANDMARKS",
        help="landmark pairs: .csv (header name,sx,sy,sz,tx,ty,tz or x,y,z,tx,ty,tz; comma, semicolon or "
        'whitespace separated) or .json {"source": [...], "target": [...]}; with TARGET: the source points, '
        "a MeshLab PickPoints .pp or a .csv of name,x,y,z",
    )
    p.add_argument(
        "target",
        metavar="TARGET",
        nargs="?",
        default=None,
        help="the target points (.pp or .csv of name,x,y,z), paired with LANDMARKS by name (inactive .pp points "
        "left out)",
    )
    p.add_argument(
        "--crs",
        default=None,
        metavar="CRS",
        help="the CRS of the landmarks (e.g. EPSG:4326 for GPS); converted into the CRS that --check-on's file "
        'records, else written into the spec as "crs" (deform then converts the scan)',
    )
    p.add_argument(
        "-o", "--output", required=True, metavar="OUTPUT", help="spec file (.json or .toml, written atomically)"
    )
    p.add_argument(
        "--radius",
        default="auto",
        metavar="R|auto",
        help="influence radius of every landmark, world units; auto (default): 2 x the median "
        "nearest-neighbour spacing, at least 2 x the largest displacement x the potential's slope",
    )
    p.add_argument("--potential", default="wyvill", help="potential of the landmarks (default wyvill)")
    p.add_argument(
        "--base",
        default="auto",
        choices=("auto", "none", "translate", "rigid", "similarity", "affine"),
        help="the global part, fitted first by least squares (rigid, similarity: Umeyama); auto (default): the "
        "simplest that the landmarks determine well (the smallest leave-one-out error), reported",
    )
    p.add_argument(
        "--axes",
        default="xyz",
        choices=("xyz", "z"),
        help="z: correct heights only (the horizontal never moves; base none, translate or affine: a tilted plane)",
    )
    p.add_argument(
        "--check-on",
        default=None,
        metavar="FILE",
        help="the scan: folds checked at its points, its CRS for --crs, the residuals after writing to its "
        "coordinates (LAS scales, float32); an error when no landmark lies within its bounds",
    )
    p.add_argument(
        "--report",
        default=None,
        metavar="CSV",
        help="per landmark: name, error before, after, after writing to --check-on's coordinates and left out "
        "(dx, dy, dz, d each; where it lands minus where it belongs)",
    )
    p.add_argument(
        "--max-condition", type=float, default=1e12, help="refuse a system worse conditioned than this (1e12)"
    )

    p = _command(
        sub,
        "examples",
        _cmd_examples,
        "list the specs of the paper's experiments, or copy them out",
        "List the example specs shipped with metadeform (the paper's experiments), or copy them into a folder with -o.",
    )
    p.add_argument("-o", "--output", default=None, metavar="DIR", help="copy every example into DIR")

    p = _command(
        sub,
        "demo",
        _cmd_demo,
        "reproduce the paper's figure 3 on the cow (writes ./out/)",
        "Deform pymeshlab's sample cow with a segment constraint along its back (the paper's "
        "figure 3); write the mesh and a before/after PNG.",
    )
    p.add_argument("-o", "--out", default=None, help="output folder (default: ./out, with --all ./out/gallery)")
    p.add_argument("--spec", default=None, help="another spec for the cow (e.g. data/fig6_cow_sphere.json)")
    p.add_argument("--all", action="store_true", help="the whole gallery of the paper's figures (README)")
    p.add_argument("--figures", default=None, metavar="NAME,...", help="with --all: only these figures")
    p.add_argument("--teapot", default=None, metavar="MESH", help="with --all: a teapot mesh for figure 4")
    p.add_argument(
        "--thumbnails", default=None, metavar="DIR", help="with --all: also small copies of the pictures (docs/gallery)"
    )
    p.add_argument(
        "--animation",
        default=None,
        help="an animation file (data/*_animation.json): one mesh per frame and a PNG strip",
    )
    p.add_argument("--no-image", action="store_true", help="write the mesh only (no rendering)")

    p = _command(
        sub,
        "animate",
        _cmd_animate,
        "deform a file by every frame of a keyed spec (and render a GIF and an MP4)",
        'Deform INPUT by the frames of SPEC, a spec with keyed values ({"keys": [[t, value], ...]}): '
        "frame k of N is the spec at t0 + k (t_last - t0) / (N - 1); writes DIR/frame_0000.EXT, ... "
        "(streamed, every attribute kept) and with --movie DIR/animation.gif and DIR/animation.mp4.",
    )
    p.add_argument("spec", metavar="SPEC", help="keyed spec file (.json or .toml)")
    p.add_argument("input", metavar="INPUT", help="input file (never modified)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder")
    p.add_argument("--frames", type=int, default=None, help="number of frames (default: one per key time)")
    p.add_argument("--format", default=None, metavar="EXT", help="extension of the frame files (default: INPUT's)")
    p.add_argument("--movie", action="store_true", help="also render the frames into a GIF and an MP4")
    p.add_argument("--fps", type=float, default=12.0, help="movie frames per second (default 12)")
    p.add_argument("--width", type=int, default=480, help="movie width in pixels (default 480)")
    p.add_argument("--height", type=int, default=360, help="movie height in pixels (default 360)")
    p.add_argument("--threads", type=int, default=None, help="worker threads (default: all cores)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar, print nothing on success")

    p = _command(
        sub,
        "edit",
        _cmd_edit,
        "edit constraints on a scan or mesh in the browser (viser)",
        "A local editor in the browser: INPUT (any format deform reads; at most --max-points shown, a uniform "
        "random sample beyond) deformed live by the constraints, colored by f, folds (det J <= 0) in their own "
        "color; constraints added, moved with gizmos and typed into the panel, checked as validate checks them. "
        "Save spec writes OUT (or SPEC), atomically, and only there. Stop it with Ctrl-C.",
    )
    p.add_argument("input", metavar="INPUT", help="the scan or mesh shown (never modified)")
    p.add_argument("--spec", metavar="SPEC", default=None, help="the spec to start from (.json or .toml)")
    p.add_argument(
        "-o",
        "--output",
        metavar="OUT",
        default=None,
        help="what Save spec writes (default: SPEC, else INPUT's name with .spec.json); Save landmarks writes "
        "OUT's name with .landmarks.csv",
    )
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to listen on (default 127.0.0.1: this machine only; another is a warning, since anyone "
        "who reaches the port can edit)",
    )
    p.add_argument("--port", type=int, default=8080, help="port (default 8080; the next free one if taken)")
    p.add_argument("--no-browser", action="store_true", help="do not open the page in the browser")
    p.add_argument(
        "--max-points",
        type=_point_count,
        default=2_000_000,
        metavar="N",
        help="the most preview points (default 2e6; a uniform random sample of the file beyond)",
    )
    p.add_argument("--up", default="+z", choices=("+z", "+y", "+x", "-z", "-y", "-x"), help="up direction (+z)")
    p.add_argument(
        "--landmarks",
        nargs="+",
        metavar="FILE",
        help="landmarks to start from, as metadeform fit reads them: a .csv of pairs, SOURCE.pp TARGET.pp "
        "paired by name, or one .pp of picked points (their targets start where they are)",
    )

    p = _command(
        sub,
        "bench",
        _cmd_bench,
        "run the benchmark table",
        "Time metadeform against a plain C++ loop, culled numpy, the memory floor and the peers of each "
        "section; methods timed round robin, medians, ratios from the same run.",
    )
    p.add_argument("--json", metavar="FILE", default=None, help="also write the table's rows as JSON to FILE")
    p.add_argument(
        "--sizes",
        type=_sizes,
        default=None,
        help="comma-separated point counts for every section (default: each section's own, 1e6,1e7 for the core)",
    )
    p.add_argument("--repeat", type=int, default=5, help="timed runs per case (median reported)")
    p.add_argument(
        "--only",
        action="append",
        default=None,
        metavar="SECTION",
        help="run only this section (core, vdb, meshlab, open3d, io, batch, solve, blender, edit); repeatable",
    )
    p.add_argument(
        "--work-dir",
        metavar="DIR",
        default=None,
        help="where the io and batch sections write their files (default: /dev/shm when it has room, "
        "else the temporary directory)",
    )

    p = _command(
        sub,
        "mlx",
        _cmd_mlx,
        "write a MeshLab filter script (.mlx) performing the deformation",
        "Write a MeshLab filter script that performs the deformation of SPEC with MeshLab's own "
        "filters (Filters > Show current filter script > Open script).",
    )
    p.add_argument("spec", metavar="SPEC", help="deformation spec (.json or .toml)")
    p.add_argument("-o", "--output", metavar="OUT.mlx", required=True, help="output filter script")
    p.add_argument(
        "--meshlab",
        metavar="VERSION",
        default=None,
        help="the MeshLab version that will run it, e.g. 2020.09 (Debian, Ubuntu LTS) or 2022.02; 'auto' reads "
        "the installed pymeshlab or meshlabserver (default: the newest, as pymeshlab runs)",
    )
    p.add_argument(
        "--selected-only", action="store_true", help="move only the selected vertices (MeshLab's 'only on selection')"
    )

    p = _command(
        sub,
        "bake",
        _cmd_bake,
        "bake the mesh and points constraints of a spec into a .vdb file",
        "Bake every mesh/points constraint of SPEC into one .vdb file (grid names constraints[i]; "
        "metadata: source hash, voxel size (world units), band (voxels), mode).",
    )
    p.add_argument("spec", help="spec file (.json or .toml)")
    p.add_argument("-o", "--output", required=True, help="output .vdb file")
    p.add_argument(
        "--voxel-size",
        type=float,
        default=None,
        help="voxel size in world units for constraints that give none (default: derived "
        "from the radius and the shape's size)",
    )

    p = _command(
        sub,
        "deform-volume",
        _cmd_deform_volume,
        "deform the grids of a .vdb file",
        "Resample every float grid of IN (level sets, fog volumes) through the inverse of SPEC's deformation.",
    )
    p.add_argument("spec", help="spec file (.json or .toml)")
    p.add_argument("input", help="input .vdb file")
    p.add_argument("-o", "--output", required=True, help="output .vdb file")
    p.add_argument("--tol", type=float, default=1e-3, help="Newton tolerance, voxels (default 1e-3)")
    p.add_argument("--max-iter", type=int, default=30, help="Newton steps per voxel (default 30)")
    p.add_argument(
        "--fail-on-fold",
        action="store_true",
        help="exit 2 (nothing written) where the deformation folds, instead of counting",
    )

    p = _command(
        sub,
        "batch",
        _cmd_batch,
        "deform many files (folders, glob patterns) with one spec, locally or on a Dask cluster",
        "Deform every INPUT (files, folders, glob patterns that metadeform expands itself) by SPEC into "
        "OUTDIR, mirroring the inputs' relative paths; mesh and points constraints are baked once into "
        "OUTDIR/.metadeform/; one report line per file in OUTDIR/report.jsonl. Exit status 0: every file ok; "
        "1: some file failed (the rest were done); 2: a usage or spec error (nothing written).",
    )
    p.add_argument("spec", metavar="SPEC", help="spec file (.json or .toml)")
    p.add_argument("inputs", metavar="INPUT", nargs="+", help="files, folders and glob patterns (never modified)")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output folder (made if missing)")
    p.add_argument("-r", "--recursive", action="store_true", help="also the files in the folders inside folders")
    p.add_argument(
        "--format", default=None, metavar="EXT", help="write every output with this extension (a conversion)"
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=None,
        metavar="N",
        help="worker processes (default: the cores; not with --scheduler)",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="tcp://HOST:PORT",
        help="run on this Dask cluster (workers must see the inputs and OUTDIR)",
    )
    p.add_argument(
        "--resume", action="store_true", help="skip the files an earlier run finished (ok and output unchanged)"
    )
    p.add_argument("--threads", type=int, default=None, metavar="T", help="threads of each file's deformer (default 1)")
    p.add_argument(
        "--split",
        type=int,
        default=None,
        metavar="POINTS",
        help="split binary PLY and .npy files with more points across workers (default 2^24; 0: never)",
    )
    p.add_argument("--keep-normals", action="store_true", help="do not transform the normals")
    p.add_argument(
        "--drop-attributes",
        action="store_true",
        help="in a conversion, drop (with a warning) what the output format cannot hold instead of failing the file",
    )
    p.add_argument("--columns", default=None, metavar="x,y,z,...", help="text inputs: the column names")
    p.add_argument("--crs", default=None, metavar="CRS", help=_CRS_HELP.format(what="inputs that record none"))
    p.add_argument("--check", action="store_true", help="report min det J and the folded points of each file")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress and no summary (failures still on stderr)")
    return parser


def _extensions() -> str:
    from .io import EXTENSIONS

    return ", ".join(EXTENSIONS)


def _version() -> str:
    """The version and the instruction set of the core's kernels (chosen at import)."""
    from . import __version__, _core

    return f"{__version__} ({_core.simd_line()})"


#: Commands with one output: a signal after it is complete (about to be renamed into place) lets
#: the command finish (metadeform._signals.commit); before, it commits nothing.
_ONE_OUTPUT = frozenset({"deform", "solve", "fit", "mlx", "bake", "deform-volume"})


class _Warnings:
    """Warnings while a command runs: metadeform's own (:class:`MetadeformWarning`) as one line
    each, ``metadeform: warning: ...``, a repeated one once; every library's (numpy's "divide by
    zero", laspy's, pyproj's) and the libraries' log records are not shown: what they say reaches
    the user as metadeform's own message where it matters (METADEFORM_TRACEBACK=1 shows them)."""

    def __init__(self) -> None:
        self.shown: set[str] = set()

    def show(self, message: Any, category: Any, filename: str, lineno: int, file: Any = None, line: Any = None) -> None:
        if not (isinstance(category, type) and issubclass(category, MetadeformWarning)):
            if os.environ.get("METADEFORM_TRACEBACK"):
                print(f"metadeform: library warning: {category.__name__}: {message}", file=sys.stderr)
            return
        text = " ".join(str(message).split())
        if text not in self.shown:
            self.shown.add(text)
            print(f"metadeform: warning: {text}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 success, 2 user error, 128 + N on signal N,
    70 for an internal error: a bug, reported in one line unless METADEFORM_TRACEBACK is set).

    Every outcome is one line on stderr: a signal at any moment (metadeform._signals: from the
    package's first import on, where the process is the command line), a full disk or the file
    size limit (the file being written named, metadeform.io._atomic.write_fault), an input that
    changed while it was read, a parser's recursion or memory error, an unexpected exception."""
    previous: dict[int, Any] = {}
    logged: Any = None
    unraisable: Any = None
    _signals.reset()
    try:
        if _main_thread():
            handlers = dict.fromkeys(_signals.SIGNALS, _signals.on_signal)
            if hasattr(signal, "SIGXFSZ"):  # a write beyond ulimit -f: EFBIG, not the end of the process
                handlers[signal.SIGXFSZ] = _signals.on_file_size
            for s, h in handlers.items():
                previous[s] = signal.signal(s, h)
        logged = _quiet_logging()
        unraisable, sys.unraisablehook = sys.unraisablehook, _unraisable
        with warnings.catch_warnings():
            warnings.simplefilter("always")
            warnings.showwarning = _Warnings().show
            code = _run(argv)
        if _signals.received() is not None and not _signals.committed() and code < 128:
            _signals.check()  # the command swallowed the signal: it is reported all the same
        return code
    except BaseException as exc:
        signum = _signals.received()
        if signum is None and isinstance(exc, _signals.Interrupted):  # pragma: no cover - raised by hand
            signum = exc.signum
        if signum is None:
            raise
        _discard_all()
        print(_signals.message(signum), file=sys.stderr)
        return 128 + signum
    finally:
        if logged is not None:
            logged()
        if unraisable is not None:
            sys.unraisablehook = unraisable
        if _signals.is_command_line():  # the status is decided: a late signal changes nothing
            for s in previous:
                signal.signal(s, signal.SIG_IGN)
        else:  # a program calling main: its handlers back, and no signal left for its next call
            for s, h in previous.items():
                signal.signal(s, h)
            _signals.reset()


def _unraisable(u: Any) -> None:
    """An exception Python cannot raise (in a destructor, or a library's callback that cannot
    fail: lazrs flushing the file it wrote when it is dropped): not printed (Python would print
    its traceback). A signal among them is recorded all the same (metadeform._signals) and
    reported once, by main; METADEFORM_TRACEBACK=1 shows them."""
    if os.environ.get("METADEFORM_TRACEBACK"):
        sys.__unraisablehook__(u)


def _discard_all() -> None:
    """Remove the temporary files a signal left (metadeform.io._atomic.discard_all), where the
    io package is loaded (else none was made)."""
    atomic = sys.modules.get("metadeform.io._atomic")
    if atomic is not None:
        atomic.discard_all()


def _quiet_logging() -> Callable[[], None] | None:
    """Keep the libraries' log records off stderr (Python shows warnings of loggers without a
    handler through ``logging.lastResort``); returns the undo."""
    if os.environ.get("METADEFORM_TRACEBACK"):
        return None
    import logging

    root = logging.getLogger()
    handler = logging.NullHandler()
    root.addHandler(handler)
    return lambda: root.removeHandler(handler)


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _run(argv: list[str] | None) -> int:
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return 2
        if args.command in _ONE_OUTPUT:
            _signals.arm()
        return int(args.func(args) or 0)
    except BaseException as exc:
        if _signals.received() is not None and not _signals.committed():
            raise _signals.Interrupted(_signals.received() or 0) from None  # main reports it
        if isinstance(exc, (SystemExit, KeyboardInterrupt, GeneratorExit)):
            raise
        return _fault(exc)


def _fault(exc: BaseException) -> int:
    """The one line of a command's exception, and the exit status."""
    if isinstance(exc, (_UsageError, MetadeformError)):
        print(f"metadeform: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    if isinstance(exc, OSError):
        name = getattr(exc, "filename", None)
        if name:
            from .io._atomic import target_of

            name = target_of(name) or name
        where = f"{name}: " if name else ""
        print(f"metadeform: error: {where}{exc.strerror or ' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    if isinstance(exc, MemoryError):
        print("metadeform: error: out of memory (the input, or what the command builds from it)", file=sys.stderr)
        return 2
    if isinstance(exc, RecursionError):
        print("metadeform: error: nested too deeply to read (the input or the spec)", file=sys.stderr)
        return 2
    if os.environ.get("METADEFORM_TRACEBACK"):
        raise exc
    msg = " ".join(str(exc).split())
    print(
        f"metadeform: internal error: {type(exc).__name__}: {msg} "
        "(a bug in metadeform; METADEFORM_TRACEBACK=1 shows where)",
        file=sys.stderr,
    )
    return 70


if __name__ == "__main__":
    sys.exit(main())
