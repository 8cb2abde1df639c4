"""The editor's preview: a sample of the input (at most N points, drawn while the file is streamed)
and its deformation by the current constraints, computed with the C++ core and colored by f.

A point is colored by the fraction of the largest offset it moves, ``|Deform(P) - P| / max_i |dD_i|``
(paper eq. 3: 1 on a constraint, 0 from R_i on), on the heat map of the gallery (dark violet: a
little, pale yellow: all of it); points that do not move keep :data:`REST_COLOR`, and points where
the map folds (det J <= 0) are :data:`FOLD_COLOR`. Positions are sent relative to an origin (the
sample's bounding-box centre), so that float32 keeps the precision of far-from-zero scan
coordinates.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .._arrays import as_points
from ..deformer import Deformer

__all__ = [
    "Sample",
    "Frame",
    "Preview",
    "sample_points",
    "sample_file",
    "REST_COLOR",
    "FOLD_COLOR",
    "DEFAULT_MAX_POINTS",
]

#: Preview points at most, by default.
DEFAULT_MAX_POINTS = 2_000_000
#: Color (RGB, 0-255) of the points that do not move.
REST_COLOR = (178, 178, 178)
#: Color (RGB, 0-255) of the points where det J <= 0.
FOLD_COLOR = (0, 200, 255)


@dataclass(frozen=True)
class Sample:
    """The points the editor shows: a uniform random sample of a file's finite points.

    Attributes
    ----------
    points : (n, 3) float64 or float32 ndarray
        Positions in world units, in the file's dtype (the preview deforms them as
        :func:`metadeform.process.deform_file` deforms the file).
    index : (n,) int64 ndarray
        Each point's index in the file, increasing.
    total : int
        Points in the file.
    method : str
        ``"all"`` (every finite point) or ``"random"`` (a uniform sample without replacement).
    """

    points: np.ndarray
    index: np.ndarray
    total: int
    method: str

    def describe(self) -> str:
        """One line for the panel: how many points are shown, and how they were chosen."""
        n = len(self.points)
        if self.method == "all":
            return f"all {n:,} points" + (f" ({self.total - n:,} not finite left out)" if n < self.total else "")
        return f"{n:,} of {self.total:,} points, a uniform random sample"


def _choose(total: int, max_points: int, seed: int) -> np.ndarray | None:
    if total <= max_points:
        return None
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(total, size=max_points, replace=False)).astype(np.int64)


def _finite(points: np.ndarray, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    keep = np.isfinite(points).all(axis=1)
    if keep.all():
        return points, index
    return points[keep], index[keep]


def sample_points(points: np.ndarray, max_points: int = DEFAULT_MAX_POINTS, seed: int = 0) -> Sample:
    """A :class:`Sample` of at most ``max_points`` of an array's finite points.

    Parameters
    ----------
    points : (N, 3) float64 or float32 array_like
        World units.
    max_points : int
        The most points kept (>= 1).
    seed : int
        Seed of the random sample (the same seed, the same points).
    """
    pts = as_points(points)
    pick = _choose(len(pts), int(max_points), seed)
    index = np.arange(len(pts), dtype=np.int64) if pick is None else pick
    kept, index = _finite(pts if pick is None else pts[pick], index)
    return Sample(np.ascontiguousarray(kept), index, len(pts), "all" if pick is None else "random")


def sample_file(path: str | os.PathLike, max_points: int = DEFAULT_MAX_POINTS, seed: int = 0) -> Sample:
    """A :class:`Sample` of a file of any format :mod:`metadeform.io` reads, streamed in chunks
    (bounded memory: the sample and one chunk).

    Parameters
    ----------
    path : path
        The scan or mesh (a mesh: its vertices).
    max_points : int
        The most points kept (>= 1).
    seed : int
        Seed of the random sample.
    """
    from .. import io

    with io.open(path) as src:
        total = int(src.n_points)
        pick = _choose(total, int(max_points), seed)
        parts, idx, start = [], [], 0
        for chunk in src.chunks():
            n = len(chunk.points)
            if pick is None:
                sel = np.arange(start, start + n, dtype=np.int64)
                parts.append(np.array(chunk.points))
            else:
                a, b = np.searchsorted(pick, [start, start + n])
                sel = pick[a:b]
                parts.append(np.asarray(chunk.points)[sel - start])
            idx.append(sel)
            start += n
    dtype = parts[0].dtype if parts else np.float64
    pts = np.concatenate(parts).astype(dtype, copy=False) if parts else np.zeros((0, 3))
    index = np.concatenate(idx) if idx else np.zeros(0, np.int64)
    kept, index = _finite(pts.reshape(-1, 3), index)
    return Sample(np.ascontiguousarray(kept), index, total, "all" if pick is None else "random")


@dataclass(frozen=True)
class Frame:
    """One deformed preview.

    Attributes
    ----------
    positions : (n, 3) float32 ndarray
        Deformed positions relative to :attr:`Preview.origin`, world units (the preview's own
        buffer: rewritten by the next :meth:`Preview.deform`).
    colors : (n, 3) uint8 ndarray
        RGB per point (the preview's own buffer too).
    moved : int
        Points whose position changed.
    min_det : float
        Smallest det J over the moved points (1.0 where none moved: the map is the identity
        wherever no constraint reaches).
    folded : int
        Points where det J <= 0.
    """

    positions: np.ndarray
    colors: np.ndarray
    moved: int
    min_det: float
    folded: int


def _heat_lut() -> np.ndarray:
    from ..gallery.fields import colormap

    return np.round(colormap(np.linspace(0.0, 1.0, 256)) * 255).astype(np.uint8)


class Preview:
    """The sample, deformed by one deformer after another, into preallocated buffers.

    Parameters
    ----------
    sample : Sample
        The points (rest positions).
    origin : (3,) array_like, optional
        What is subtracted from every position sent (default: the sample's bounding-box centre).
    """

    def __init__(self, sample: Sample, origin: np.ndarray | None = None):
        self.sample = sample
        pts = sample.points
        if origin is None:
            origin = 0.5 * (pts.min(axis=0) + pts.max(axis=0)) if len(pts) else np.zeros(3)
        self.origin = np.asarray(origin, dtype=np.float64).reshape(3)
        self.deformed = np.empty_like(pts)
        self._ne = np.empty(pts.shape, dtype=bool)
        self._positions = np.empty(pts.shape, dtype=np.float32)
        self._colors = np.empty(pts.shape, dtype=np.uint8)
        self._rest_colors = np.empty(pts.shape, dtype=np.uint8)
        self._rest_colors[:] = REST_COLOR
        self._lut = _heat_lut()
        #: The rest positions relative to the origin, ``(n, 3) float32``.
        self.rest_positions = (pts - self.origin).astype(np.float32)

    def deform(self, deformer: Deformer) -> Frame:
        """Deform the sample and color it.

        Parameters
        ----------
        deformer : Deformer

        Returns
        -------
        Frame
            Positions and colors (the preview's buffers), moved points, min det J, folded points.
        """
        pts = self.sample.points
        out = self.deformed
        deformer(pts, out=out)
        ne = np.not_equal(out, pts, out=self._ne)
        moved = np.flatnonzero(ne[:, 0] | ne[:, 1] | ne[:, 2])
        # contiguous copies of the rest state, then the moved points (a strided (N, 3) - (3,) is slow)
        np.copyto(self._positions, self.rest_positions)
        np.copyto(self._colors, self._rest_colors)
        min_det, folded = 1.0, 0
        if len(moved):
            mp = pts[moved]
            md = out[moved]
            self._positions[moved] = md - self.origin
            disp = md - mp
            largest = max(
                (float(np.linalg.norm(c.offset)) for c in deformer.constraints if c.offset is not None), default=0
            )
            dist = np.sqrt(np.einsum("ij,ij->i", disp, disp, dtype=np.float64))
            largest = largest or float(dist.max()) or 1.0
            q = np.clip(dist * (255.0 / largest), 0, 255).astype(np.intp)
            rgb = self._lut[q]
            report = deformer.check(mp)
            min_det, folded = float(report.min_det), int(report.folded.size)
            if folded:
                rgb[report.folded] = FOLD_COLOR
            self._colors[moved] = rgb
        return Frame(self._positions, self._colors, int(len(moved)), min_det, folded)
