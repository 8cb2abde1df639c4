"""Coordinates as a file stores them: what a point becomes once written to a file of that kind.

A LAS/LAZ/COPC file stores integers, ``rint((v - offset) / scale)`` with the scales and offsets of
its header (a geometry read from one carries them in its ``las/header`` metadata); a file read as
float32 (PLY, PCD, OBJ written as float) stores float32; text and float64 formats store the value.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

__all__ = ["stored_coordinates", "coordinate_step"]


def _las_header(geometry: Any) -> dict | None:
    meta = getattr(geometry, "metadata", None) or {}
    raw = meta.get("las/header")
    if raw is None:
        return None
    doc = json.loads(bytes(raw).decode("utf-8"))
    return doc if isinstance(doc, dict) and "scales" in doc and "offsets" in doc else None


def coordinate_step(geometry: Any) -> str:
    """What :func:`stored_coordinates` rounds to, for messages: ``"LAS scales (0.01, 0.01, 0.01)"``,
    ``"float32"`` or ``"float64"``.

    Parameters
    ----------
    geometry : metadeform.io.Geometry
    """
    h = _las_header(geometry)
    if h is not None:
        return f"LAS scales ({', '.join(f'{float(v):g}' for v in h['scales'])})"
    return str(np.asarray(geometry.points).dtype)


def stored_coordinates(points: Any, geometry: Any) -> np.ndarray:
    """Points as the file that ``geometry`` was read from would store them.

    Parameters
    ----------
    points : (N, 3) array_like
        World units.
    geometry : metadeform.io.Geometry
        A file's geometry (:func:`metadeform.io.read`): its LAS scales and offsets, or the dtype of
        its points.

    Returns
    -------
    (N, 3) float64 ndarray
        The stored values, read back as world units.
    """
    P = np.asarray(points, dtype=np.float64)
    h = _las_header(geometry)
    if h is not None:
        scale = np.asarray(h["scales"], dtype=np.float64)
        offset = np.asarray(h["offsets"], dtype=np.float64)
        return np.rint((P - offset) / scale) * scale + offset
    dtype = np.asarray(geometry.points).dtype
    return P.astype(dtype).astype(np.float64) if dtype == np.float32 else P.copy()
