#!/usr/bin/env python3
"""Deform a point cloud, mesh or line set file with a metadeform spec, through Open3D's I/O.

    python plugins/open3d/deform_geometry.py SPEC INPUT OUTPUT [--kind auto|mesh|pointcloud|lineset]
                                             [--tensor] [--threads N]

The geometry is read with Open3D (``read_triangle_mesh`` / ``read_point_cloud`` / ``read_line_set``,
or the tensor readers with ``--tensor``), deformed by :func:`metadeform.open3d.deform` (colors, UVs
and other attributes kept; normals carried by the Jacobian) and written with Open3D to a temporary
file in OUTPUT's folder, then renamed onto OUTPUT. The input is never modified. To keep a file's
exact layout and every property Open3D does not know, use ``metadeform deform`` instead.
"""

from __future__ import annotations

import argparse
import os
import secrets
import sys


def _read(o3d, path: str, kind: str, tensor: bool):
    ext = os.path.splitext(path)[1].lower()
    if kind == "auto":
        if ext in (".pcd", ".pts", ".xyz", ".xyzn", ".xyzrgb"):
            kind = "pointcloud"
        else:
            kind = "mesh"
    if kind == "lineset":
        return o3d.io.read_line_set(path), kind
    if kind == "pointcloud":
        g = o3d.t.io.read_point_cloud(path) if tensor else o3d.io.read_point_cloud(path)
        return g, kind
    g = o3d.t.io.read_triangle_mesh(path) if tensor else o3d.io.read_triangle_mesh(path, enable_post_processing=False)
    if n_points(g) and n_triangles(g) == 0 and ext == ".ply":
        # a PLY without faces is a point cloud
        g = o3d.t.io.read_point_cloud(path) if tensor else o3d.io.read_point_cloud(path)
        kind = "pointcloud"
    return g, kind


def n_points(g) -> int:
    """Vertex or point count of a legacy or tensor geometry (0 where it has none)."""
    for attr in ("vertices", "points"):
        if hasattr(g, attr):
            return len(getattr(g, attr))
    attrs = g.vertex if hasattr(g, "vertex") else g.point
    return len(attrs["positions"]) if "positions" in attrs else 0


def n_triangles(g) -> int:
    """Triangle count of a legacy or tensor mesh (a tensor mesh read from a point-cloud PLY has no
    ``indices`` at all)."""
    if hasattr(g, "triangles"):
        return len(g.triangles)
    return len(g.triangle["indices"]) if "indices" in g.triangle else 0


def _write(o3d, g, kind: str, path: str) -> None:
    """Write into a temporary folder next to ``path`` (with the final file name, so an OBJ's
    ``mtllib`` line names the right .mtl), then rename every written file into place."""
    directory = os.path.dirname(os.path.abspath(path))
    tmpdir = os.path.join(directory, f".{os.path.basename(path)}.{secrets.token_hex(6)}.tmp")
    os.mkdir(tmpdir)
    tensor = hasattr(g, "to_legacy")
    try:
        tmp = os.path.join(tmpdir, os.path.basename(path))
        if kind == "lineset":
            ok = o3d.io.write_line_set(tmp, g)
        elif kind == "pointcloud":
            ok = (o3d.t.io.write_point_cloud if tensor else o3d.io.write_point_cloud)(tmp, g)
        else:
            ok = (o3d.t.io.write_triangle_mesh if tensor else o3d.io.write_triangle_mesh)(tmp, g)
        if not ok or not os.path.isfile(tmp):
            raise SystemExit(f"error: {path}: Open3D could not write this file")
        for name in os.listdir(tmpdir):  # the file itself last: it is the one readers look for
            if name != os.path.basename(path):
                os.replace(os.path.join(tmpdir, name), os.path.join(directory, name))
        os.replace(tmp, os.path.abspath(path))
    finally:
        for name in os.listdir(tmpdir):
            os.remove(os.path.join(tmpdir, name))
        os.rmdir(tmpdir)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("spec", help="deformation spec (.json or .toml)")
    ap.add_argument("input", help="input geometry (any format Open3D reads)")
    ap.add_argument("output", help="output geometry (format from the extension)")
    ap.add_argument("--kind", choices=("auto", "mesh", "pointcloud", "lineset"), default="auto")
    ap.add_argument(
        "--tensor", action="store_true", help="use Open3D's tensor geometry (keeps float32 and custom attributes)"
    )
    ap.add_argument("--threads", type=int, default=None, help="worker threads (default: all cores)")
    args = ap.parse_args(argv)

    import metadeform as md
    from metadeform.errors import require
    from metadeform.open3d import deform

    o3d = require("open3d", "plugins/open3d/deform_geometry.py", "pip install 'metadeform[open3d]'")
    if not os.path.isfile(args.input):
        print(f"error: {args.input}: no such file", file=sys.stderr)
        return 2
    try:
        deformer = md.Deformer.from_spec(args.spec, threads=args.threads)
    except md.MetadeformError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    g, kind = _read(o3d, args.input, args.kind, args.tensor)
    if n_points(g) == 0:
        print(f"error: {args.input}: Open3D read no points (unsupported or broken file)", file=sys.stderr)
        return 2
    out = deform(g, deformer)
    _write(o3d, out, kind, args.output)
    print(
        f"{args.output}: {n_points(out)} {'vertices' if kind == 'mesh' else 'points'} deformed "
        f"by {len(deformer)} constraint(s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
