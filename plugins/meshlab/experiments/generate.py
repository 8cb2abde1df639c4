"""Write a MeshLab filter script (.mlx) for each of the paper's experiments in ``data/``.

    python plugins/meshlab/experiments/generate.py

The specs in ``data/`` (see ``data/README.md``) are the one source of the experiments; this
writes ``<name>.mlx`` for each spec, and ``<name>_frame<k>.mlx`` for each frame of an animation
file (``data/*_animation.json``: a spec, the constraint to animate and its offsets).
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

from metadeform.mlx import write_mlx

HERE = Path(__file__).resolve().parent
DATA = HERE.parent.parent.parent / "data"


def experiments() -> dict[str, dict]:
    """Experiment name -> spec dict, for every spec and animation frame in data/."""
    out = {}
    for path in sorted(DATA.glob("*.json")):
        doc = json.loads(path.read_text())
        if path.stem.endswith("_animation"):
            base = json.loads((path.parent / doc["spec"]).read_text())
            for k, offset in enumerate(doc["offsets"]):
                spec = copy.deepcopy(base)
                spec["constraints"][doc.get("constraint", 0)]["offset"] = offset
                out[f"{path.stem}_frame{k}"] = spec
        else:
            out[path.stem] = doc
    return out


def main() -> None:
    for name, spec in experiments().items():
        write_mlx(spec, HERE / f"{name}.mlx")
        print(f"{name}.mlx")


if __name__ == "__main__":
    main()
