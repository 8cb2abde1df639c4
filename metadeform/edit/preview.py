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

import dataclasses
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._arrays import as_points
from ..deformer import Deformer

__all__ = [
    "spatial_order",
    "BLOCK",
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
FOLD_COLOR = (0, 255, 255)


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
        Deformed positions relative to :attr:`Preview.origin`, world units, in the order of
        :attr:`Preview.sample` (the preview's own buffer: rewritten by the next
        :meth:`Preview.deform`).
    colors : (n, 3) uint8 ndarray
        RGB per point (the preview's own buffer too).
    moved : int
        Points whose position changed.
    min_det : float
        Smallest det J over the moved points (1.0 where none moved: the map is the identity
        wherever no constraint reaches; see :meth:`Preview.check_folds`).
    folded : int
        Points where det J <= 0.
    blocks : (m,) int64 ndarray
        The blocks (:meth:`Preview.block`) whose positions or colors differ from the previous
        frame's: the only ones to send.
    """

    positions: np.ndarray
    colors: np.ndarray
    moved: int
    min_det: float
    folded: int
    blocks: np.ndarray


#: One color, one float32 position as single items (row assignments: one copy per row).
_RGB = np.dtype((np.void, 3))
_XYZ = np.dtype((np.void, 12))
#: Points per block of the preview (a power of two), see :class:`Preview`.
BLOCK = 1 << 16


def _heat_lut() -> np.ndarray:
    from ..gallery.fields import colormap

    return np.round(colormap(np.linspace(0.0, 1.0, 256)) * 255).astype(np.uint8)


def _spread(v: np.ndarray) -> np.ndarray:
    """The 10 low bits of ``v`` spread to every third bit (a Morton code's part)."""
    v = v.astype(np.uint64) & np.uint64(0x3FF)
    for shift, mask in ((16, 0x030000FF), (8, 0x0300F00F), (4, 0x030C30C3), (2, 0x09249249)):
        v = (v | (v << np.uint64(shift))) & np.uint64(mask)
    return v


def deformer_has_base(deformer: Deformer) -> bool:
    """Whether a deformer has a global base (every point moves)."""
    return getattr(deformer, "base", None) is not None


def _runs(blocks: np.ndarray) -> list[tuple[int, int]]:
    """Runs ``[a, z)`` of consecutive block numbers in a sorted array."""
    if len(blocks) == 0:
        return []
    cut = np.flatnonzero(np.diff(blocks) != 1) + 1
    return [(int(r[0]), int(r[-1]) + 1) for r in np.split(blocks, cut)]


def spatial_order(points: np.ndarray) -> np.ndarray:
    """A permutation that puts nearby points next to each other: the Z order (Morton code) of
    the points on a grid of 1024 cubic cells across the longest side of their bounding box,
    ``(n,) int64``."""
    if len(points) == 0:
        return np.zeros(0, np.int64)
    lo, hi = points.min(axis=0), points.max(axis=0)
    cell = float((hi - lo).max()) / 1023.0 or 1.0  # one cell size: a flat scan's blocks are patches, not slabs
    q = ((points - lo) / cell).astype(np.int64)
    code = _spread(q[:, 0]) | (_spread(q[:, 1]) << np.uint64(1)) | (_spread(q[:, 2]) << np.uint64(2))
    return np.argsort(code, kind="stable").astype(np.int64)


class Preview:
    """The sample, deformed by one deformer after another, into preallocated buffers.

    The points are kept in Z order (:func:`spatial_order`) and cut into blocks of :data:`BLOCK`
    points, each a compact piece of space: an edit that moves a region changes a few blocks, and
    only those are sent.

    Parameters
    ----------
    sample : Sample
        The points (rest positions); :attr:`sample` holds them in Z order.
    origin : (3,) array_like, optional
        What is subtracted from every position sent (default: the sample's bounding-box centre).
    """

    def __init__(self, sample: Sample, origin: np.ndarray | None = None):
        order = spatial_order(sample.points)
        sample = Sample(np.ascontiguousarray(sample.points[order]), sample.index[order], sample.total, sample.method)
        self.sample = sample
        pts = sample.points
        if origin is None:
            origin = 0.5 * (pts.min(axis=0) + pts.max(axis=0)) if len(pts) else np.zeros(3)
        self.origin = np.asarray(origin, dtype=np.float64).reshape(3)
        self.deformed = np.empty_like(pts)
        self.n_blocks = -(-len(pts) // BLOCK)
        self._ne = np.empty(pts.shape, dtype=bool)
        self._positions = np.empty(pts.shape, dtype=np.float32)
        self._colors = np.empty(pts.shape, dtype=np.uint8)
        self._colors_rows = self._colors.view(_RGB).reshape(-1)
        self._positions_rows = self._positions.view(_XYZ).reshape(-1)
        self._rest_colors = np.empty(pts.shape, dtype=np.uint8)
        self._rest_colors[:] = REST_COLOR
        self._lut = _heat_lut()
        #: The rest positions relative to the origin, ``(n, 3) float32``.
        self.rest_positions = (pts - self.origin).astype(np.float32)
        np.copyto(self._positions, self.rest_positions)
        np.copyto(self._colors, self._rest_colors)
        self._changed = np.arange(self.n_blocks, dtype=np.int64)  # the first frame: every block
        ends = np.minimum(np.arange(1, self.n_blocks + 1) * BLOCK, len(pts))
        starts = np.arange(self.n_blocks) * BLOCK
        self._block_lo = np.array([pts[a:z].min(axis=0) for a, z in zip(starts, ends)]).reshape(-1, 3)
        self._block_hi = np.array([pts[a:z].max(axis=0) for a, z in zip(starts, ends)]).reshape(-1, 3)
        np.copyto(self.deformed, pts)
        self._origin_rows = np.zeros(0)
        self._pieces: list[tuple[slice, np.ndarray | None]] = []

    def _origins(self, m: int) -> np.ndarray:
        """The origin repeated m times, flat ``(3 m,) float64`` (grown as needed)."""
        if len(self._origin_rows) < 3 * m:
            self._origin_rows = np.tile(self.origin, max(m, 2 * len(self._origin_rows) // 3))
        return self._origin_rows[: 3 * m]

    def _reach(self, deformer: Deformer) -> np.ndarray:
        """The blocks whose bounding boxes meet a constraint's influence bounds (all of them
        under a global base, which moves every point)."""
        if deformer_has_base(deformer):
            return np.arange(self.n_blocks)
        if self.n_blocks == 0 or len(deformer) == 0:
            return np.zeros(0, np.int64)
        boxes = deformer.bounds()  # (K, 2, 3): outside every box nothing moves, bit for bit
        meets = np.all(
            (self._block_lo[:, None, :] <= boxes[None, :, 1, :]) & (self._block_hi[:, None, :] >= boxes[None, :, 0, :]),
            axis=2,
        ).any(axis=1)
        return np.flatnonzero(meets)

    def block(self, b: int) -> slice:
        """The points of block ``b``."""
        return slice(b * BLOCK, min((b + 1) * BLOCK, len(self.sample.points)))

    def _heat(self, disp: np.ndarray, largest: float) -> np.ndarray:
        """Heat colors of displacements, ``(m, 3) uint8``: f = |d| / ``largest`` on the LUT."""
        dist = np.sqrt(disp[:, 0] ** 2 + disp[:, 1] ** 2 + disp[:, 2] ** 2)
        q = np.clip(dist * (255.0 / largest), 0, 255).astype(np.intp)
        return np.take(self._lut, q, axis=0)

    def deform(self, deformer: Deformer, check: bool = True) -> Frame:
        """Deform the sample and color it.

        Parameters
        ----------
        deformer : Deformer
        check : bool
            Also compute det J and give the folded points their color (:meth:`check_folds`);
            False leaves that to a call of :meth:`check_folds` once the positions are sent (the
            frame's ``min_det`` is then 1 and ``folded`` 0).

        Returns
        -------
        Frame
            Positions and colors (the preview's buffers), moved points, min det J, folded points,
            the blocks changed since the previous frame.
        """
        pts = self.sample.points
        out = self.deformed
        reach = self._reach(deformer)
        for b in np.setdiff1d(self._changed, reach):  # moved before, out of reach now: back to rest
            sl = self.block(int(b))
            out[sl] = pts[sl]
        stale = set(self._changed.tolist())  # what the previous frame moved: back to rest before it is written

        def restore(blocks: Any) -> None:
            for b in blocks:
                if b in stale:
                    sl = self.block(int(b))
                    self._positions[sl] = self.rest_positions[sl]
                    self._colors[sl] = self._rest_colors[sl]
                    stale.discard(b)

        largest = max(
            (float(np.linalg.norm(c.offset)) for c in deformer.constraints if c.offset is not None), default=0.0
        )
        pieces: list[tuple[slice, np.ndarray | None]] = []
        touched = []
        moved = 0
        for a, z in _runs(reach):  # the core on each run of blocks in reach, into the preview's buffer
            sl = slice(self.block(a).start, self.block(z - 1).stop)
            P, Q = pts[sl], out[sl]
            deformer(P, out=Q)
            ne = np.not_equal(Q, P, out=self._ne[sl])
            mask = ne[:, 0] | ne[:, 1] | ne[:, 2]
            idx = np.flatnonzero(mask)
            if not len(idx):
                continue
            blocks = idx // BLOCK
            touched.append(a + blocks[np.r_[True, blocks[1:] != blocks[:-1]]])
            moved += len(idx)
            if 3 * len(idx) > len(mask):  # dense: whole rows of the run (rewritten: nothing to restore)
                stale.difference_update(range(a, z))
                pos = self._positions[sl]
                np.subtract(Q.reshape(-1), self._origins(len(Q)), out=pos.reshape(-1), casting="unsafe")
                rgb = self._heat(pos - self.rest_positions[sl], largest or 1.0)  # float32 is enough for a color
                rgb[~mask] = REST_COLOR
                self._colors[sl] = rgb
                pieces.append((sl, None))
                continue
            restore(range(a, z))
            mp = np.take(P, idx, axis=0)  # (np.take: a row gather several times faster than P[idx])
            md = np.take(Q, idx, axis=0)
            rows = np.empty(md.shape, np.float32)  # md - origin, flat (an (m, 3) - (3,) loop is slow)
            np.subtract(md.reshape(-1), self._origins(len(md)), out=rows.reshape(-1), casting="unsafe")
            self._positions_rows[sl.start + idx] = rows.view(_XYZ).reshape(-1)  # 12-byte rows: one copy each
            self._colors_rows[sl.start + idx] = self._heat(md - mp, largest or 1.0).view(_RGB).reshape(-1)
            pieces.append((sl, idx))
        restore(sorted(stale))
        self._pieces = pieces
        now = np.concatenate(touched) if touched else np.zeros(0, np.int64)
        changed = np.union1d(self._changed, now).astype(np.int64)
        self._changed = now
        frame = Frame(self._positions, self._colors, moved, 1.0, 0, changed)
        if check:
            min_det, folded, _ = self.check_folds(deformer)
            frame = dataclasses.replace(frame, min_det=min_det, folded=folded)
        return frame

    def check_folds(self, deformer: Deformer) -> tuple[float, int, np.ndarray]:
        """det J at the points the last :meth:`deform` moved (with the points of the stretches
        where most moved: det J = 1 where nothing reaches); the folded ones get
        :data:`FOLD_COLOR`.

        Returns
        -------
        min_det : float
            Smallest det J (1.0 when nothing moved).
        folded : int
            Points where det J <= 0.
        blocks : (m,) int64 ndarray
            The blocks whose colors changed (those holding a folded point).
        """
        pts = self.sample.points
        min_det, folded, where = 1.0, 0, []
        for sl, idx in self._pieces:
            report = deformer.check(pts[sl] if idx is None else np.take(pts[sl], idx, axis=0))
            min_det = min(min_det, float(report.min_det))
            if report.folded.size:
                at = sl.start + (report.folded if idx is None else idx[report.folded])
                self._colors[at] = FOLD_COLOR
                folded += int(at.size)
                where.append(np.unique(at // BLOCK))
        return min_det, folded, (np.unique(np.concatenate(where)) if where else np.zeros(0, np.int64))
