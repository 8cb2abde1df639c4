#!/usr/bin/env python3
"""Show a spec's constraints (constraint, region of influence, offset arrow) with a geometry.

    python plugins/open3d/view_constraints.py SPEC [GEOMETRY] [--png OUT.png] [--size 800x600]
                                              [--view X,Y,Z] [--no-deform] [--no-influence]

With GEOMETRY (a mesh or point cloud Open3D reads) the window / picture shows the undeformed
geometry with the constraints on the left and the deformed one on the right (before | after, same
camera). ``--png`` renders headlessly (Open3D's OffscreenRenderer) instead of opening a window.
Without GEOMETRY only the constraints are shown. The default view looks from +x+y+z (``--view``
sets the direction from the scene towards the camera; the image's up is +y).
"""

from __future__ import annotations

import argparse
import os
import sys


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("spec", help="deformation spec (.json or .toml)")
    ap.add_argument("geometry", nargs="?", help="mesh or point cloud to deform and show")
    ap.add_argument("--png", help="write a picture here instead of opening a window")
    ap.add_argument("--size", default="800x600", help="panel size WxH in pixels (default 800x600)")
    ap.add_argument("--view", default="1.8,0.6,1.0", help="view direction x,y,z (default 1.8,0.6,1.0)")
    ap.add_argument("--no-deform", action="store_true", help="show only the undeformed geometry")
    ap.add_argument("--no-influence", action="store_true", help="do not draw the regions of influence")
    args = ap.parse_args(argv)

    import numpy as np

    import metadeform as md
    from metadeform import render, viz
    from metadeform.errors import require
    from metadeform.open3d import deform

    o3d = require("open3d", "plugins/open3d/view_constraints.py", "pip install 'metadeform[open3d]'")
    try:
        deformer = md.Deformer.from_spec(args.spec)
        width, height = (int(x) for x in args.size.lower().split("x"))
        direction = [float(x) for x in args.view.split(",")]
    except (md.MetadeformError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    overlay = viz.constraint_geometry(deformer, influence=not args.no_influence)
    before, after = list(overlay), None
    if args.geometry:
        if not os.path.isfile(args.geometry):
            print(f"error: {args.geometry}: no such file", file=sys.stderr)
            return 2
        g = o3d.io.read_triangle_mesh(args.geometry, enable_post_processing=False)
        if len(g.triangles) == 0:
            g = o3d.io.read_point_cloud(args.geometry)
        if len(np.asarray(g.vertices if hasattr(g, "vertices") else g.points)) == 0:
            print(f"error: {args.geometry}: Open3D read no points", file=sys.stderr)
            return 2
        if isinstance(g, o3d.geometry.TriangleMesh):
            g.compute_vertex_normals()
        before = [g] + overlay
        if not args.no_deform:
            after = [deform(g, deformer)] + viz.constraint_geometry(deformer, influence=False)
    if args.png:
        scene = before + (after or [])
        camera = render.camera_for(scene, direction=direction)
        if after is not None:
            render.render_before_after(before, after, args.png, camera=camera, width=width, height=height)
        else:
            render.write_png(render.render_geometries(before, camera=camera, width=width, height=height), args.png)
        print(args.png)
        return 0
    if after is not None:  # place the deformed copy to the right of the original
        box = render._bounds(before)
        shift = np.array([1.15 * (box[1, 0] - box[0, 0]), 0.0, 0.0])
        after = [type(a)(a).translate(shift) for a in after]
    o3d.visualization.draw_geometries(before + (after or []), window_name="metadeform constraints")
    return 0


if __name__ == "__main__":
    sys.exit(main())
