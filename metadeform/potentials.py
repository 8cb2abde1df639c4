"""Potential functions f(t) of the normalized distance t = r / R (paper eq. 2 and section 2).

Every potential is 1 at t = 0 and 0 from t = 1 on. A plateau radius R_U (0 <= R_U < R, world
units) keeps f = 1 for r <= R_U and applies the potential to (r - R_U) / (R - R_U)
(docs/paper.md, correction 3).

========== ===================================================== =============
spec        f(t), 0 <= t <= 1                                      paper
========== ===================================================== =============
wyvill      1 - 22/9 t^2 + 17/9 t^4 - 4/9 t^6 (default)            eq. 2, correction 1
murakami    (1 - t^2)^2                                           cited [15]
nishimura   1 - 3 t^2 (t <= 1/3), 3/2 (1 - t)^2 (t > 1/3)          cited [15]
linear      1 - t
{"bezier": [g0, ..., gn]}  sum_j g_j B_j^n(t), g0 = 1, gn = 0     section 2, correction 4
========== ===================================================== =============
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from math import comb
from typing import Any

import numpy as np

from ._arrays import as_scalar, fmt
from .errors import SpecError

__all__ = ["Potential", "parse_potential", "NAMED_POTENTIALS", "WYVILL_BEZIER"]

#: Core ids of the named potentials (the order of md::Potential::Type in potentials.h).
NAMED_POTENTIALS = {"wyvill": 0, "murakami": 1, "nishimura": 2, "linear": 3}
_BEZIER_ID = 4
#: Wyvill's sextic as a degree-6 Bezier potential (docs/paper.md, correction 4).
WYVILL_BEZIER = (1.0, 1.0, 113 / 135, 23 / 45, 4 / 27, 0.0, 0.0)
#: Largest Bezier potential degree the core accepts.
MAX_BEZIER_DEGREE = 63


@dataclass(frozen=True)
class Potential:
    """A potential function: a name, or Bezier control values.

    Parameters
    ----------
    name : str
        One of ``"wyvill"``, ``"murakami"``, ``"nishimura"``, ``"linear"`` or ``"bezier"``.
    control_values : sequence of float, optional
        Bezier control values g_0 = 1, ..., g_n = 0, 2 to 64 of them (only for ``"bezier"``;
        kept as a tuple).

    Raises
    ------
    SpecError
        An unknown name, or control values that are missing, misplaced or out of range.
    """

    name: str = "wyvill"
    control_values: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        # the one check of a potential, for the constructor and the spec (parse_potential) alike
        if self.name == "bezier":
            object.__setattr__(self, "control_values", _bezier_values(self.control_values, "potential.control_values"))
        elif self.name not in NAMED_POTENTIALS:
            raise SpecError(
                f"potential: unknown potential {self.name!r}; expected one of {', '.join(NAMED_POTENTIALS)} or 'bezier'"
            )
        elif self.control_values is not None:
            raise SpecError(f"potential.control_values: only for 'bezier', not {self.name!r}")

    def to_spec(self) -> Any:
        """The spec value: the name, or ``{"bezier": [g0, ..., gn]}``."""
        return {"bezier": list(self.control_values or ())} if self.name == "bezier" else self.name

    def _core(self) -> tuple[int, list[float]]:
        if self.name == "bezier":
            return _BEZIER_ID, list(self.control_values or ())
        return NAMED_POTENTIALS[self.name], []

    def __call__(self, t: Any) -> np.ndarray:
        """Evaluate f(t) for normalized distances t (dimensionless); 0 for t >= 1.

        Parameters
        ----------
        t : array_like
            Normalized distances r / R.

        Returns
        -------
        float64 ndarray of t's shape
        """
        t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
        if self.name == "wyvill":
            f = 1 - 22 / 9 * t**2 + 17 / 9 * t**4 - 4 / 9 * t**6
        elif self.name == "murakami":
            f = (1 - t**2) ** 2
        elif self.name == "nishimura":
            f = np.where(t <= 1 / 3, 1 - 3 * t**2, 1.5 * (1 - t) ** 2)
        elif self.name == "linear":
            f = 1 - t
        else:
            g = self.control_values or ()
            n = len(g) - 1
            f = sum(gj * comb(n, j) * t**j * (1 - t) ** (n - j) for j, gj in enumerate(g))
        return np.where(t >= 1, 0.0, f)

    def derivative(self, t: Any) -> np.ndarray:
        """df/dt at normalized distances t (dimensionless), analytic; 0 for t <= 0 and t >= 1.

        Parameters
        ----------
        t : array_like
            Normalized distances r / R.

        Returns
        -------
        float64 ndarray of t's shape
        """
        t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
        if self.name == "wyvill":
            d = t * (-44 / 9 + t**2 * (68 / 9 - 24 / 9 * t**2))
        elif self.name == "murakami":
            d = -4 * t * (1 - t**2)
        elif self.name == "nishimura":
            d = np.where(t <= 1 / 3, -6 * t, -3 * (1 - t))
        elif self.name == "linear":
            d = -np.ones_like(t)
        else:  # Bezier: n sum_j (g_{j+1} - g_j) B_j^{n-1}(t)
            g = self.control_values or ()
            n = len(g) - 1
            d = np.zeros_like(t)
            for j in range(n):
                d = d + n * (g[j + 1] - g[j]) * comb(n - 1, j) * t**j * (1 - t) ** (n - 1 - j)
        return np.where((t > 0) & (t < 1), d, 0.0)

    def profile(
        self, r: Any, radius: float, plateau: float = 0.0, derivative: bool = False
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The weight f(r) of a constraint at distances r, with its plateau (docs/paper.md, correction 3).

        f = 1 for r <= R_U, else f((r - R_U) / (R - R_U)); 0 from R on.

        Parameters
        ----------
        r : array_like
            Distances to the constraint, world units.
        radius : float
            Influence radius R, world units.
        plateau : float
            Plateau radius R_U, world units, 0 <= R_U < R.
        derivative : bool
            Also return df/dr.

        Returns
        -------
        f : float64 ndarray of r's shape
        dfdr : float64 ndarray of r's shape, per world unit, or None without ``derivative``
        """
        width = float(radius) - float(plateau)
        t = np.clip((np.asarray(r, dtype=np.float64) - float(plateau)) / width, 0.0, None)
        f = self(t)
        return f, (self.derivative(t) / width if derivative else None)

    def max_slope(self) -> float:
        """Largest |f'(t)| over [0, 1] (dimensionless), for the fold warning (computed once per
        potential: a deformer of 10,000 constraints asks it 10,000 times)."""
        return _max_slope(self)


@functools.lru_cache(maxsize=256)
def _max_slope(potential: Potential) -> float:
    t = np.linspace(0.0, 1.0, 20001)[1:-1]
    return float(np.abs(potential.derivative(t)).max())


def parse_potential(value: Any, path: str) -> Potential:
    """Read a potential from its spec value; ``path`` names it in errors."""
    if isinstance(value, Potential):
        return value
    if isinstance(value, str):
        if value in NAMED_POTENTIALS:
            return Potential(value)
        raise SpecError(
            f"{path}: unknown potential {value!r}; expected one of "
            f'{", ".join(NAMED_POTENTIALS)} or {{"bezier": [g0, ..., gn]}}'
        )
    if isinstance(value, dict):
        if set(value) != {"bezier"}:
            raise SpecError(f'{path}: expected {{"bezier": [g0, ..., gn]}}, got keys {sorted(value)}')
        return Potential("bezier", _bezier_values(value["bezier"], f"{path}.bezier"))
    raise SpecError(f'{path}: expected a potential name or {{"bezier": [...]}}, got {fmt(value)}')


def _bezier_values(g: Any, path: str) -> tuple[float, ...]:
    """Bezier control values checked (2 to 64 finite numbers, g_0 = 1, g_n = 0), as a tuple."""
    if not isinstance(g, (list, tuple, np.ndarray)):
        raise SpecError(f"{path}: expected a list of control values, got {fmt(g)}")
    if not 2 <= len(g) <= MAX_BEZIER_DEGREE + 1:
        raise SpecError(f"{path}: needs 2 to {MAX_BEZIER_DEGREE + 1} control values, got {len(g)}")
    vals = tuple(as_scalar(v, f"{path}[{i}]") for i, v in enumerate(g))
    if vals[0] != 1.0:
        raise SpecError(f"{path}[0]: the first control value must be 1 (f = 1 on the constraint), got {fmt(vals[0])}")
    if vals[-1] != 0.0:
        raise SpecError(
            f"{path}[{len(vals) - 1}]: the last control value must be 0 (f = 0 at the radius), got {fmt(vals[-1])}"
        )
    return vals
