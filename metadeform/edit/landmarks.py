"""The editor's landmarks: points of the scan clicked in landmark mode, each with a target typed or
dragged; the warp that lands them (:func:`metadeform.fit.fit_landmarks`) is previewed live and the
pairs are written as CSV (:func:`metadeform.io.landmarks.write_landmarks`,
``name,sx,sy,sz,tx,ty,tz``), the file ``metadeform fit`` reads.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from ..errors import MetadeformError

__all__ = ["LandmarkSet"]


class LandmarkSet:
    """Named landmark pairs (``L1``, ``L2``, ...), in the order they were clicked."""

    def __init__(self) -> None:
        self.names: list[str] = []
        self.sources = np.zeros((0, 3))
        self.targets = np.zeros((0, 3))
        self.status = "no landmarks: turn on landmark mode and click the scan"
        self._count = 0
        self._fit_key: bytes | None = None
        self._fit: Any = None

    def __len__(self) -> int:
        return len(self.names)

    def load(self, names: Any, sources: Any, targets: Any) -> None:
        """Start from landmark pairs read from a file (``metadeform fit``'s: a ``.csv`` of pairs, two
        MeshLab ``.pp`` files paired by name, or one ``.pp`` whose targets start at the points)."""
        self.names = [str(n) for n in names]
        self.sources = np.array(sources, dtype=np.float64).reshape(-1, 3)
        self.targets = np.array(targets, dtype=np.float64).reshape(-1, 3)
        self._count = len(self.names)
        self._fit_key = self._fit = None
        self.status = f"{len(self)} landmarks read"

    def add(self, source: Any, target: Any = None) -> int:
        """Add a landmark at ``source`` (world units) with its target (default: where it is);
        returns its index."""
        s = np.asarray(source, dtype=np.float64).reshape(1, 3)
        t = s if target is None else np.asarray(target, dtype=np.float64).reshape(1, 3)
        self._count += 1
        while f"L{self._count}" in self.names:  # names read from a file stay unique
            self._count += 1
        self.names.append(f"L{self._count}")
        self.sources = np.vstack([self.sources, s])
        self.targets = np.vstack([self.targets, t])
        return len(self.names) - 1

    def set_target(self, k: int, value: Any) -> str | None:
        """Set landmark ``k``'s target; returns the message when ``value`` is not 3 finite numbers."""
        from .._arrays import as_vec3

        try:
            t = as_vec3(value, f"landmarks[{k}].target")
        except MetadeformError as exc:
            return str(exc)
        self.targets = self.targets.copy()
        self.targets[k] = t
        return None

    def remove(self, k: int) -> None:
        del self.names[k]
        self.sources = np.delete(self.sources, k, axis=0)
        self.targets = np.delete(self.targets, k, axis=0)

    def _pairs(self) -> Any:
        from ..io.landmarks import Landmarks

        return Landmarks(tuple(self.names), self.sources.copy(), self.targets.copy())

    def fit(self, state: Any, diag: float) -> Any:
        """The deformer that lands every landmark on its target (None without a move), cached
        while the landmarks stay; :attr:`status` says how it went."""
        from ..deformer import Deformer
        from ..fit import fit_landmarks

        moving = np.any(self.sources != self.targets, axis=1)
        if not moving.any():
            self.status = f"{len(self)} landmarks, none moved: drag or type a target"
            return None
        key = self.sources.tobytes() + self.targets.tobytes()
        if key == self._fit_key:
            return self._fit
        radius: Any = "auto" if len(self) >= 2 else 0.2 * diag
        try:
            fit = fit_landmarks(self.sources, self.targets, radius=radius)
            deformer = Deformer.from_spec(fit.spec)
        except MetadeformError as exc:
            self.status = f"fit refused: {exc}"
            self._fit_key, self._fit = key, None
            return None
        self.status = f"fit: {len(self)} landmarks, radius {fit.radius:.4g}, worst residual {fit.solve.residual:.3g}"
        self._fit_key, self._fit = key, deformer
        return deformer

    def save(self, path: str | os.PathLike) -> str:
        """Write the pairs as CSV (``name,sx,sy,sz,tx,ty,tz``), atomically; returns the path."""
        from ..io.landmarks import write_landmarks

        return write_landmarks(path, self._pairs())
