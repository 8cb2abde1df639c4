"""The ``metadeform`` command line: argument parsing and error printing only.

Every user error (a bad spec, a broken or missing file, bad arguments) prints one line on stderr,
``metadeform: error: ...``, and exits with status 2, leaving no output file behind.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import sys

from .errors import MetadeformError

__all__ = ["main"]

# Modules that add subcommands with register_cli(subparsers) (each imports heavy things lazily).
_COMMAND_MODULES = ("metadeform.mlx", "metadeform.vdb")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        raise _UsageError(f"{self.prog}: {message} (see --help)")


class _UsageError(Exception):
    pass


def _cmd_deform(args) -> int:
    from . import io
    from .deformer import Deformer

    deformer = Deformer.from_spec(args.spec, threads=args.threads)
    geom = io.read(args.input)
    points = deformer(geom.points)
    normals = None
    if geom.normals is not None and not args.keep_normals:
        normals = deformer.transform_normals(geom.points, geom.normals)
    io.write(geom.with_points(points, normals), args.output)
    if not args.quiet:
        moved = int((points != geom.points).any(axis=1).sum()) if len(points) else 0
        print(f"{args.output}: {len(points)} points, {moved} moved by {len(deformer)} constraints")
    return 0


def _cmd_validate(args) -> int:
    from .deformer import Deformer

    d = Deformer.from_spec(args.spec)
    kinds = {}
    for c in d.constraints:
        kinds[c.kind] = kinds.get(c.kind, 0) + 1
    summary = ", ".join(f"{n} {k}" for k, n in kinds.items()) or "no constraints"
    print(f"{args.spec}: valid ({summary})")
    return 0


def _cmd_schema(args) -> int:
    from .spec import schema

    print(json.dumps(schema(), indent=2))
    return 0


def _cmd_demo(args) -> int:
    from .demo import run_animation, run_demo

    if args.animation:
        paths = run_animation(args.animation, out_dir=args.out)
    else:
        paths = run_demo(out_dir=args.out, spec=args.spec, image=not args.no_image)
    for name, path in paths.items():
        print(f"{name}: {path}")
    return 0


def _cmd_bench(args) -> int:
    from .bench import run_bench

    run_bench(sizes=args.sizes, repeat=args.repeat, sections=args.only, out=sys.stdout)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="metadeform", description=(
        "Constrained space deformation by generalized metaballs: every point P moves to "
        "P + sum_i offset_i f(r(P, C_i), radius_i)."))
    parser.add_argument("--version", action="version", version=f"metadeform {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    p = sub.add_parser("deform", help="deform a point cloud or mesh file (.npy, .xyz, .txt, .pts, .ply, .obj)",
                       description="Deform the vertices of INPUT by SPEC and write OUTPUT, keeping every "
                                   "other attribute of the file; normals are carried by the Jacobian.")
    p.add_argument("spec", metavar="SPEC", help="spec file (.json or .toml)")
    p.add_argument("input", metavar="INPUT", help="input file (never modified)")
    p.add_argument("-o", "--output", required=True, metavar="OUTPUT", help="output file (written atomically)")
    p.add_argument("--threads", type=int, default=None, help="worker threads (default: all cores)")
    p.add_argument("--keep-normals", action="store_true", help="do not transform the normals")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    p.set_defaults(func=_cmd_deform)

    p = sub.add_parser("validate", help="check a spec file", description="Check SPEC; print a summary or the first error.")
    p.add_argument("spec", metavar="SPEC")
    p.set_defaults(func=_cmd_validate)

    p = sub.add_parser("schema", help="print the JSON Schema of the spec format")
    p.set_defaults(func=_cmd_schema)

    p = sub.add_parser("demo", help="reproduce the paper's figure 3 on the cow (writes ./out/)",
                       description="Deform pymeshlab's sample cow with a segment constraint along its back "
                                   "(the paper's figure 3); write the mesh and a before/after PNG.")
    p.add_argument("--out", default="out", help="output folder (default: ./out)")
    p.add_argument("--spec", default=None, help="another spec for the cow (e.g. data/fig6_cow_sphere.json)")
    p.add_argument("--animation", default=None, help="an animation file (data/*_animation.json): one mesh per frame and a PNG strip")
    p.add_argument("--no-image", action="store_true", help="write the mesh only (no rendering)")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("bench", help="run the benchmark table",
                       description="Time metadeform against a vectorized numpy implementation and the "
                                   "numpy copy floor; medians of repeated runs, ratios from the same run.")
    p.add_argument("--sizes", type=lambda s: [int(float(x)) for x in s.split(",")], default=[10**6, 10**7],
                   help="comma-separated point counts (default: 1e6,1e7)")
    p.add_argument("--repeat", type=int, default=5, help="timed runs per case (median reported)")
    p.add_argument("--only", action="append", default=None, metavar="SECTION",
                   help="run only this section (core, vdb, meshlab, open3d); repeatable")
    p.set_defaults(func=_cmd_bench)

    for name in _COMMAND_MODULES:
        if importlib.util.find_spec(name) is not None:
            mod = importlib.import_module(name)
            if hasattr(mod, "register_cli"):
                mod.register_cli(sub)
    return parser


def _version() -> str:
    from . import __version__

    return __version__


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 success, 2 user error)."""
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return 2
        return int(args.func(args) or 0)
    except _UsageError as exc:
        print(f"metadeform: error: {exc}", file=sys.stderr)
        return 2
    except MetadeformError as exc:
        print(f"metadeform: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"metadeform: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("metadeform: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
