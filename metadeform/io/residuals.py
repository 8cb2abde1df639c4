"""The residual report of a landmark fit (``metadeform fit --report residuals.csv``).

One row per landmark: its name, then for each stage (``before`` the warp, ``after`` it, after
writing to the file's ``stored`` coordinates, ``leave_one_out``) the error dx, dy, dz and its
length d = |(dx, dy, dz)|, where the landmark is (or is predicted) minus where it belongs, in the
spec's units. A stage that was not computed for a landmark is left empty.
"""

from __future__ import annotations

import csv
import os
from typing import Any

import numpy as np

__all__ = ["write_residuals"]


def _cell(v: float) -> str:
    return "" if not np.isfinite(v) else repr(float(v))


def write_residuals(path: str | os.PathLike, names: Any, stages: dict[str, Any]) -> str:
    """Write a residual report as CSV, atomically.

    Parameters
    ----------
    path : str or os.PathLike
    names : sequence of str
        One per landmark.
    stages : dict of str to (K, 3) array_like
        Stage name -> the errors (NaN rows: not computed), in the order the columns are written.

    Returns
    -------
    str
        The path written.
    """
    from ._atomic import atomic_output

    labels = [str(n) for n in names]
    blocks = []
    header = ["name"]
    for stage, err in stages.items():
        e = np.asarray(err, dtype=np.float64).reshape(len(labels), 3)
        blocks.append(np.column_stack([e, np.linalg.norm(e, axis=1)]))
        header += [f"{stage}_{c}" for c in ("dx", "dy", "dz", "d")]
    table = np.hstack(blocks) if blocks else np.zeros((len(labels), 0))
    p = os.fspath(path)
    with atomic_output(p, "w") as f:
        w = csv.writer(f, lineterminator="\n")  # names quoted where they need it
        w.writerow(header)
        w.writerows([n, *(_cell(v) for v in row)] for n, row in zip(labels, table.tolist(), strict=True))
    return p
