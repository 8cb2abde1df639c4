"""Write the paper's experiments as spec files and MeshLab filter scripts.

    python plugins/meshlab/experiments/generate.py

Figures of Jin & Peng, "General Constrained Deformations Based on Generalized Metaballs":

* fig3_cow_segment_back: the cow deformed by a line-segment constraint placed along its back.
* fig4_teapot_two_polygons: the teapot deformed by two planar constraints, one above the lid,
  one at the left end of the handle (Utah teapot, y up, spout towards +x).
* fig5_cow_polygon_45deg and fig7_frame_*: a planar constraint to the right of the cow's head at
  45 degrees to the ground plane; fig. 7 animates its offset (frames at 25/50/75/100 %).
* fig6_cow_sphere_head and fig8_frame_*: a sphere constraint at the cow's head; fig. 8 animates
  its offset.

The cow coordinates are those of pymeshlab's sample ``cow.obj`` (y up, head towards +z, bounding
box about [-0.28, 0.29] x [-0.62, 0.46] x [-0.88, 0.88]).
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

from metadeform.mlx import write_mlx

HERE = Path(__file__).resolve().parent

S = math.sqrt(0.5)

EXPERIMENTS = {
    "fig3_cow_segment_back": {"constraints": [
        {"kind": "segment", "start": [0.0, 0.30, -0.45], "end": [0.0, 0.30, 0.35], "radius": 0.25,
         "offset": [0.0, 0.15, 0.0]},
    ]},
    "fig4_teapot_two_polygons": {"constraints": [
        {"kind": "polygon", "vertices": [[-0.6, 3.3, -0.6], [0.6, 3.3, -0.6], [0.6, 3.3, 0.6], [-0.6, 3.3, 0.6]],
         "radius": 0.9, "offset": [0.0, 0.7, 0.0]},
        {"kind": "polygon", "vertices": [[-3.1, 1.3, -0.4], [-3.1, 1.3, 0.4], [-3.1, 2.5, 0.4], [-3.1, 2.5, -0.4]],
         "radius": 0.8, "offset": [-0.7, 0.0, 0.0]},
    ]},
    # square, 0.3 x 0.3, centred 0.12 to the right (-x) of the head, tilted 45 degrees about z
    "fig5_cow_polygon_45deg": {"constraints": [
        {"kind": "polygon",
         "vertices": [[-0.36 - 0.15 * S, 0.25 - 0.15 * S, 0.55], [-0.36 + 0.15 * S, 0.25 + 0.15 * S, 0.55],
                      [-0.36 + 0.15 * S, 0.25 + 0.15 * S, 0.85], [-0.36 - 0.15 * S, 0.25 - 0.15 * S, 0.85]],
         "radius": 0.3, "offset": [-0.15, 0.0, 0.0]},
    ]},
    "fig6_cow_sphere_head": {"constraints": [
        {"kind": "sphere", "center": [0.0, 0.25, 0.75], "sphere_radius": 0.05, "radius": 0.3,
         "offset": [0.0, 0.1, 0.15]},
    ]},
}


def _frames(base: str, prefix: str) -> dict:
    out = {}
    for pct in (25, 50, 75, 100):
        spec = copy.deepcopy(EXPERIMENTS[base])
        for c in spec["constraints"]:
            c["offset"] = [v * pct / 100 for v in c["offset"]]
        out[f"{prefix}_{pct:03d}"] = spec
    return out


ALL = {**EXPERIMENTS, **_frames("fig5_cow_polygon_45deg", "fig7_frame"),
       **_frames("fig6_cow_sphere_head", "fig8_frame")}


def main() -> None:
    for name, spec in ALL.items():
        (HERE / f"{name}.json").write_text(json.dumps(spec, indent=2) + "\n")
        write_mlx(HERE / f"{name}.json", HERE / f"{name}.mlx")
        print(f"{name}.mlx")


if __name__ == "__main__":
    main()
