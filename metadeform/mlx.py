"""Export a deformation as a MeshLab filter script (``.mlx``).

The script performs the same deformation as :class:`metadeform.Deformer` with MeshLab's own
filters, so it runs in the MeshLab GUI (*Filters > Show current filter script > Open script >
Apply*), in ``meshlabserver`` (MeshLab 2020.09, Debian 11/12 and Ubuntu 22.04:
``meshlabserver -i in.ply -o out.ply -s script.mlx``) and through
``pymeshlab.MeshSet.load_filter_script`` without metadeform installed.

MeshLab versions
----------------
A filter's name and parameters in a script are those of one MeshLab version: MeshLab 2020.09
refuses a script written for 2021.10 or later ("filter Define New Per Vertex Custom Scalar
Attribute not found") and the other way round. ``meshlab="2020.09"`` (``metadeform mlx
--meshlab 2020.09``) writes for that version; the default is the newest (what pymeshlab runs), and
``"auto"`` reads the version of the installed pymeshlab or ``meshlabserver``. The names that
differ are kept in one table, :data:`metadeform._meshlab_versions.RELEASES`.

A spec's ``mask`` on ``quality``, ``red``, ``green``, ``blue`` or ``alpha`` becomes a condition of
the coordinate functions (``x = (q>=0.5)?(x+md_dx):x``): the other vertices keep their exact
coordinates; a mask on any other attribute is refused, naming it.

``selected_only=True`` (``--selected-only``) sets the coordinate filter's *only on selection*: only
the selected vertices move (with no vertex selected, the vertices of the selected faces; with no
selection at all MeshLab refuses the filter: "Cannot apply only on selection").

How the script computes
-----------------------
MeshLab's muparser filters are used as a small register machine:

* ``Define New Per Vertex Custom Scalar Attribute`` (pymeshlab:
  ``compute_new_custom_scalar_attribute_per_vertex``; "Define New Per Vertex Attribute" in 2020.09)
  evaluates one muparser expression per vertex (in double precision) and stores it in a custom
  attribute (double in double-precision builds such as pymeshlab's; float in 2020.09). The
  expression may read ``x, y, z`` and every existing custom attribute, including the one it
  overwrites. These attributes, all named ``md_*``, are the registers: distances (``md_r``),
  parameters of a search (``md_lo``, ``md_hi``), plane coordinates of a polygon (``md_u``,
  ``md_v``, ``md_h``), per-constraint weights ``f(r, R)`` (``md_w0`` ... ``md_w7``) and the
  accumulated displacement (``md_dx``, ``md_dy``, ``md_dz``).
* The vertex coordinates are not touched until the very last filter, ``Per Vertex Geometric
  Function`` (``compute_coord_by_function``), which adds the displacement: ``x = x + md_dx``.
  Every pass before it therefore reads the undeformed position. (One coordinate pass costs about
  as much as fifty attribute passes, and it recomputes the normals, so there is exactly one.)

muparser refuses expressions of 20,000 characters or more; every expression written here is
measured and long sums/minima (polylines and polygons with many vertices, many constraints) are
split across passes so that none exceeds :data:`MAX_EXPRESSION` characters.

Constraint kinds a muparser expression cannot evaluate (Bezier curves, which need root finding,
and sampled kinds such as meshes, grids or point sets) raise :class:`~metadeform.errors.SpecError`.

A spec's ``base`` (the global affine part B(P) = A P + t, :func:`metadeform.spec.spec_base`) is
MeshLab's own matrix filter, ``Matrix: Set/Copy Transformation`` (pymeshlab: ``set_matrix``, the
same name and parameters in 2020.09 and since), applied after the coordinate pass with *Freeze
Matrix* (coordinates and normals changed): the coordinate pass then adds A^-1 d instead of the
displacement d, so that the vertex lands on A (P + A^-1 d) + t = B(P) + d (MeshLab reads a
script's matrix in single precision: the filter gets A and t rounded to float32, and the
coordinate pass, in double, the rest: X = A_f^-1 (A P + t - t_f + d)). MeshLab's matrix
filter moves every vertex, so with a mask or ``selected_only`` the base is written into the
coordinate functions instead (``x = a00*x+a01*y+a02*z+t0+md_dx`` under the same condition), and
the other vertices keep their exact coordinates.

The registers stay on the mesh as custom attributes after the script ran (MeshLab has no filter
that deletes a custom attribute); they are not written by the usual mesh formats unless asked for.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

from ._meshlab_versions import NEWEST, RELEASES, MeshLabRelease, Param, release, require_selection
from .errors import SpecError
from .io._atomic import atomic_output
from .metrics import parse_metric

__all__ = [
    "mlx_text",
    "write_mlx",
    "mlx_passes",
    "mlx_matrix",
    "MATRIX_FILTER",
    "MAX_EXPRESSION",
    "MASK_VARIABLES",
    "EXPRESSIBLE_KINDS",
    "RELEASES",
    "NEWEST",
    "MeshLabRelease",
    "release",
]

#: Longest muparser expression written (muparser refuses 20,000 characters or more).
MAX_EXPRESSION = 8000

#: Constraint kinds the script can express.
EXPRESSIBLE_KINDS = ("point", "segment", "polyline", "polygon", "triangle", "sphere", "box", "capsule")

#: Weight registers filled before the displacement is accumulated.
N_WEIGHT_REGISTERS = 8

#: Iterations of the golden-section search for segment distances in non-Euclidean metrics
#: (the bracket shrinks to 0.618**80 ~ 2e-17 of the segment).
GOLDEN_ITERATIONS = 80

_INVPHI = (math.sqrt(5.0) - 1.0) / 2.0  # 0.618...

#: MeshLab's matrix filter (the spec's base), the same in 2020.09 and since (pymeshlab: set_matrix).
MATRIX_FILTER = "Matrix: Set/Copy Transformation"
_MATRIX_PARAMS = (
    (
        "compose",
        "Compose with current",
        "If selected, the new matrix will be composed with the current one (matrix=new*old)",
    ),
    (
        "Freeze",
        "Freeze Matrix",
        "The transformation is explicitly applied, and the vertex coordinates are actually changed",
    ),
    ("allLayers", "Apply to all visible Layers", "If selected the filter will be applied to all visible mesh layers"),
)


# --------------------------------------------------------------------------------------------
# number and vector formatting
# --------------------------------------------------------------------------------------------
def _n(value: float) -> str:
    """A float as a muparser literal that round-trips exactly (negatives parenthesized)."""
    v = float(value)
    if not math.isfinite(v):  # pragma: no cover - validated specs are finite
        raise SpecError(f"non-finite number {v!r} cannot be written to a MeshLab script")
    if v == 0.0:
        return "0"
    text = repr(v)
    if text.endswith(".0"):
        text = text[:-2]
    return f"({text})" if v < 0 else text


def _vec(value: Any, name: str) -> list[float]:
    try:
        out = [float(c) for c in value]
    except TypeError:
        raise SpecError(f"{name}: expected 3 numbers, got {value!r}") from None
    if len(out) != 3:
        raise SpecError(f"{name}: expected 3 numbers, got {len(out)}")
    return out


def _rows(value: Any, name: str) -> list[list[float]]:
    try:
        out = [[float(c) for c in row] for row in value]
    except TypeError:
        raise SpecError(f"{name}: expected a list of 3-vectors, got {value!r}") from None
    for k, row in enumerate(out):
        if len(row) != 3:
            raise SpecError(f"{name}[{k}]: expected 3 numbers, got {len(row)}")
    return out


def _sub(a, b):
    return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _unit(a):
    n = math.sqrt(_dot(a, a))
    return [c / n for c in a]


def _minus(var: str, c: float) -> str:
    """``(var - c)`` written without a double sign."""
    if c == 0.0:
        return var
    return f"({var}-{abs(c)!r})" if c > 0 else f"({var}+{abs(c)!r})"


def _lin(terms: list[tuple[float, str]], const: float = 0.0) -> str:
    """A linear combination ``sum c*e + const`` as a muparser expression (zero terms skipped)."""
    parts: list[str] = []
    for c, e in terms:
        if c == 0.0:
            continue
        mag = "" if abs(c) == 1.0 else f"{abs(c)!r}*"
        parts.append(("-" if c < 0 else "+") + mag + e)
    if const != 0.0:
        parts.append(("-" if const < 0 else "+") + repr(abs(const)))
    if not parts:
        return "0"
    text = "".join(parts)
    text = text[1:] if text[0] == "+" else text
    return f"({text})"


def _sq(e: str) -> str:
    return f"{e}^2"


# --------------------------------------------------------------------------------------------
# the program: a list of (register, expression) passes and a final coordinate pass
# --------------------------------------------------------------------------------------------
class _Program:
    def __init__(self) -> None:
        self.passes: list[tuple[str, str]] = []
        self.defined: set[str] = set()

    def set(self, reg: str, expr: str) -> None:
        if len(expr) >= MAX_EXPRESSION:  # pragma: no cover - every caller chunks
            raise SpecError(f"internal: expression for {reg} is {len(expr)} characters long")
        self.passes.append((reg, expr))
        self.defined.add(reg)

    def reduce(self, reg: str, func: str, items: list[str], empty: str) -> None:
        """``reg = func(items...)`` (func is min or a product), split across passes by length."""
        if not items:
            self.set(reg, empty)
            return
        chunk: list[str] = []
        first = True
        budget = MAX_EXPRESSION - 64

        def flush() -> None:
            nonlocal first, chunk
            args = chunk if first else [reg] + chunk
            if func == "*":
                expr = "*".join(args)
            else:
                expr = args[0] if len(args) == 1 else f"{func}({','.join(args)})"
            self.set(reg, expr)
            first = False
            chunk = []

        size = 0
        for item in items:
            if len(item) >= budget:  # pragma: no cover - single items are a few hundred chars
                raise SpecError(f"internal: a term of {reg} is {len(item)} characters long")
            if chunk and size + len(item) + 1 >= budget:
                flush()
                size = 0
            chunk.append(item)
            size += len(item) + 1
        flush()


# --------------------------------------------------------------------------------------------
# metrics and distances
# --------------------------------------------------------------------------------------------
def _metric_norm(comps: list[str], metric: Any, where: str) -> str:
    """Norm of a 3-vector whose components are the expressions ``comps``."""
    if metric is None or metric == "euclidean":
        return f"sqrt({'+'.join(_sq(c) for c in comps)})"
    if metric == "manhattan":
        return "(" + "+".join(f"abs({c})" for c in comps) + ")"
    if metric == "chebyshev":
        return f"max({','.join(f'abs({c})' for c in comps)})"
    if isinstance(metric, dict) and len(metric) == 1:
        ((key, val),) = metric.items()
        if key == "p":
            p = float(val)
            if p == 2.0:
                return _metric_norm(comps, "euclidean", where)
            if p == 1.0:
                return _metric_norm(comps, "manhattan", where)
            if math.isinf(p):
                return _metric_norm(comps, "chebyshev", where)
            return f"({'+'.join(f'abs({c})^{p!r}' for c in comps)})^{(1.0 / p)!r}"
        if key == "blend":
            u = float(val)
            l2 = _metric_norm(comps, "euclidean", where)
            linf = _metric_norm(comps, "chebyshev", where)
            if u == 0.0:
                return l2
            if u == 1.0:
                return linf
            return f"({(1.0 - u)!r}*{l2}+{u!r}*{linf})"
    raise SpecError(f"{where}.metric: cannot be expressed as a MeshLab filter script: {metric!r}")


def _seg_d2_euclid(a: list[float], b: list[float], pv=("x", "y", "z")) -> str:
    """Squared Euclidean distance from the point ``pv`` to segment ab, one expression."""
    d = _sub(b, a)
    l2 = _dot(d, d)
    rel = [_minus(pv[k], a[k]) for k in range(3)]
    if l2 == 0.0:
        return "(" + "+".join(_sq(c) for c in rel) + ")"
    # t = clamp(((P - a) . d) / |d|^2, 0, 1)
    tt = _lin([(d[k] / l2, pv[k]) for k in range(3)], -_dot(a, d) / l2)
    t = f"min(max({tt},0),1)"
    comps = [_lin([(1.0, pv[k]), (-d[k], t)], -a[k]) for k in range(3)]
    return "(" + "+".join(_sq(c) for c in comps) + ")"


def _seg_metric_search(prog: _Program, a, b, metric, where: str, out: str, first: bool) -> None:
    """``out = min(out, min_t ||P - a - t (b - a)||_metric)`` by golden-section search over t.

    ||P - a - t d|| is convex in t, so the search converges to the minimum; ties keep a minimizer
    in the bracket.
    """
    d = _sub(b, a)

    def f(tvar: str) -> str:
        comps = [_lin([(1.0, "xyz"[k]), (-d[k], tvar)], -a[k]) for k in range(3)]
        return _metric_norm(comps, metric, where)

    prog.set("md_lo", "0")
    prog.set("md_hi", "1")
    m1 = f"(md_hi-{_INVPHI!r}*(md_hi-md_lo))"
    m2 = f"(md_lo+{_INVPHI!r}*(md_hi-md_lo))"
    for _ in range(GOLDEN_ITERATIONS):
        prog.set("md_c", f"{f(m1)}<={f(m2)}")
        # new hi first: it reads the old lo; lo then reads hi, unchanged whenever lo moves
        prog.set("md_hi", f"md_c?{m2}:md_hi")
        prog.set("md_lo", f"md_c?md_lo:{m1}")
    value = f"min({f('md_lo')},{f('md_hi')},{f('0')},{f('1')})"
    prog.set(out, value if first else f"min({out},{value})")


def _distance(prog: _Program, c: dict, where: str) -> tuple[float, float]:
    """Emit passes leaving ``md_r`` = r(P, C); return (R, RU) for the potential."""
    kind = c.get("kind")
    radius = float(c["radius"]) if c.get("radius") is not None else 1.0  # 1: anisotropic point
    plateau = float(c.get("plateau", 0.0) or 0.0)
    metric = c.get("metric")
    if metric is not None and kind not in ("point", "segment", "polyline"):
        raise SpecError(f"{where}.metric: only point, segment and polyline take a metric")
    X = ("x", "y", "z")

    if kind == "point":
        center = _vec(c["center"], f"{where}.center")
        radii = c.get("radii")
        if radii is not None:
            radii = _vec(radii, f"{where}.radii")
            rot = c.get("rotation")
            rot = _rows(rot, f"{where}.rotation") if rot is not None else [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]
            # local_k = (column k of rot) . (P - C) / radii_k
            comps = []
            for k in range(3):
                col = [rot[j][k] / radii[k] for j in range(3)]
                comps.append(_lin([(col[j], X[j]) for j in range(3)], -_dot(col, center)))
            prog.set("md_r", _metric_norm(comps, metric, where))
            return 1.0, plateau
        comps = [_minus(X[k], center[k]) for k in range(3)]
        prog.set("md_r", _metric_norm(comps, metric, where))
        return radius, plateau

    if kind in ("segment", "polyline", "capsule"):
        if kind == "polyline":
            pts = _rows(c["points"], f"{where}.points")
        else:
            pts = [_vec(c["start"], f"{where}.start"), _vec(c["end"], f"{where}.end")]
        segs = list(zip(pts[:-1], pts[1:])) if len(pts) > 1 else [(pts[0], pts[0])]
        if parse_metric(metric if metric is not None else "euclidean", f"{where}.metric").is_euclidean:
            prog.reduce("md_r", "min", [_seg_d2_euclid(a, b) for a, b in segs], "0")
            prog.set("md_r", "sqrt(md_r)")
        else:
            for k, (a, b) in enumerate(segs):
                _seg_metric_search(prog, a, b, metric, where, "md_r", first=(k == 0))
        if kind == "capsule":
            prog.set("md_r", f"max(md_r-{float(c['capsule_radius'])!r},0)")
        return radius, plateau

    if kind == "sphere":
        center = _vec(c["center"], f"{where}.center")
        rs = float(c["sphere_radius"])
        comps = [_minus(X[k], center[k]) for k in range(3)]
        prog.set("md_r", f"max(sqrt({'+'.join(_sq(e) for e in comps)})-{rs!r},0)")
        return radius, plateau

    if kind == "box":
        center = _vec(c["center"], f"{where}.center")
        half = _vec(c["half_extents"], f"{where}.half_extents")
        rot = c.get("rotation")
        rot = _rows(rot, f"{where}.rotation") if rot is not None else [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]
        comps = []
        for k in range(3):
            col = [rot[j][k] for j in range(3)]
            local = _lin([(col[j], X[j]) for j in range(3)], -_dot(col, center))
            comps.append(f"max(abs({local})-{half[k]!r},0)")
        prog.set("md_r", f"sqrt({'+'.join(_sq(e) for e in comps)})")
        return radius, plateau

    if kind in ("polygon", "triangle"):
        verts = _rows(c["vertices"], f"{where}.vertices")
        if kind == "triangle" and len(verts) != 3:
            raise SpecError(f"{where}.vertices: a triangle has 3 vertices, got {len(verts)}")
        if len(verts) < 3:
            raise SpecError(f"{where}.vertices: a polygon needs at least 3 vertices, got {len(verts)}")
        n = len(verts)
        # Newell normal, in-plane basis; plane coordinates of P in md_u, md_v, md_h
        normal = [0.0, 0.0, 0.0]
        for i in range(n):
            normal = [s + t for s, t in zip(normal, _cross(verts[i], verts[(i + 1) % n]))]
        if _dot(normal, normal) == 0.0:
            raise SpecError(f"{where}.vertices: the polygon is degenerate (zero area)")
        nrm = _unit(normal)
        o = verts[0]
        # first axis: the polygon's longest edge direction projected into the plane
        edge = max((_sub(verts[(i + 1) % n], verts[i]) for i in range(n)), key=lambda e: _dot(e, e))
        e1 = _unit(_sub(edge, [nrm[k] * _dot(edge, nrm) for k in range(3)]))
        e2 = _cross(nrm, e1)
        for reg, axis in (("md_u", e1), ("md_v", e2), ("md_h", nrm)):
            prog.set(reg, _lin([(axis[j], X[j]) for j in range(3)], -_dot(axis, o)))
        uv = [(_dot(_sub(v, o), e1), _dot(_sub(v, o), e2)) for v in verts]
        # even-odd crossing test of (md_u, md_v): md_s = product of -1 per crossed edge
        crossings = []
        for i in range(n):
            (ui, vi), (uj, vj) = uv[i], uv[(i + 1) % n]
            if vi == vj:
                continue  # a horizontal edge is never crossed
            slope = (uj - ui) / (vj - vi)
            xcross = _lin(
                [
                    (1.0, "md_v"),
                ],
                -vi,
            )
            xcross = f"{_n(ui)}+{_n(slope)}*{xcross}"
            crossings.append(f"(((md_v>{_n(vi)})!=(md_v>{_n(vj)}))&&(md_u<{xcross})?(-1):1)")
        prog.reduce("md_s", "*", crossings, "1")
        # squared in-plane distance to the closed boundary
        edges = [
            _seg_d2_euclid(
                [uv[i][0], uv[i][1], 0.0], [uv[(i + 1) % n][0], uv[(i + 1) % n][1], 0.0], pv=("md_u", "md_v", "0")
            )
            for i in range(n)
        ]
        prog.reduce("md_r", "min", edges, "0")
        prog.set("md_r", "md_s<0?abs(md_h):sqrt(md_r+md_h^2)")
        return radius, plateau

    raise SpecError(f"{where} ({kind}): cannot be expressed as a MeshLab filter script")


# --------------------------------------------------------------------------------------------
# potentials
# --------------------------------------------------------------------------------------------
def _potential(t: str, potential: Any, where: str) -> str:
    """f(t) for 0 <= t < 1 as an expression of the variable/expression ``t``."""
    if potential is None or potential == "wyvill":
        return f"(1+{t}^2*((-22/9)+{t}^2*(17/9-4/9*{t}^2)))"
    if potential == "murakami":
        return f"(1-{t}^2)^2"
    if potential == "nishimura":
        return f"({t}<=1/3?1-3*{t}^2:1.5*(1-{t})^2)"
    if potential == "linear":
        return f"(1-{t})"
    if isinstance(potential, dict) and set(potential) == {"bezier"}:
        g = [float(v) for v in potential["bezier"]]
        deg = len(g) - 1
        if deg < 1:
            raise SpecError(f"{where}.potential.bezier: needs at least 2 coefficients, got {len(g)}")
        terms = []
        for j, gj in enumerate(g):
            if gj == 0.0:
                continue
            coef = gj * math.comb(deg, j)
            parts = [] if coef == 1.0 else [_n(coef)]
            if j:
                parts.append(t if j == 1 else f"{t}^{j}")
            if deg - j:
                parts.append(f"(1-{t})" if deg - j == 1 else f"(1-{t})^{deg - j}")
            terms.append("*".join(parts) or "1")
        return "(" + ("+".join(terms) or "0") + ")"
    raise SpecError(f"{where}.potential: cannot be expressed as a MeshLab filter script: {potential!r}")


def _weight(r: float, ru: float, potential: Any, where: str) -> str:
    """f(md_r) including the plateau and the cut-off at R."""
    if ru > 0.0:
        t = f"((md_r-{ru!r})/{(r - ru)!r})"
        return f"md_r<={ru!r}?1:(md_r>={r!r}?0:{_potential(t, potential, where)})"
    t = "md_r" if r == 1.0 else f"(md_r/{r!r})"
    return f"md_r>={r!r}?0:{_potential(t, potential, where)}"


# --------------------------------------------------------------------------------------------
# spec handling
# --------------------------------------------------------------------------------------------
def _constraint_dicts(spec: Any) -> list[dict]:
    """Checked constraint dicts from a spec dict, a .json/.toml path or a Deformer.

    Kinds a script cannot express are refused first, before any grid is read or baked; the others
    are then checked by the core (degenerate geometry) through a :class:`~metadeform.Deformer`.
    """
    from .deformer import Deformer, as_constraints

    constraints = as_constraints(spec, "spec")
    unsupported = [f"constraints[{i}] ({c.kind})" for i, c in enumerate(constraints) if c.kind not in EXPRESSIBLE_KINDS]
    if unsupported:
        raise SpecError(", ".join(unsupported) + ": cannot be expressed as a MeshLab filter script")
    if not isinstance(spec, Deformer):
        Deformer(constraints)
    out = []
    for i, c in enumerate(constraints):
        d = dict(_plain(c.to_dict()))
        if c.transform is not None:
            d["_transform"] = _transform_terms(c, f"constraints[{i}]")
        out.append(d)
    return out


def _transform_terms(c: Any, where: str) -> dict:
    """What a transform constraint moves a point by, T(P) - P (metadeform.transform), as muparser
    terms: ``delta[k]`` (an expression in x, y, z and, for a twist, the angle register ``{t}``)."""
    import numpy as np

    tr = c.transform
    A = tr.linear()
    pivot = tr.pivot_of(c)
    M = A - np.eye(3)
    const = np.asarray(tr.translate) + np.asarray(c.offset) - M @ pivot
    X = ("x", "y", "z")
    delta = [_lin([(float(M[k, j]), X[j]) for j in range(3)], float(const[k])) for k in range(3)]
    out: dict[str, Any] = {"delta": delta, "theta": None}
    if tr.twist is None:
        return out
    if c.kind != "segment":
        raise SpecError(
            f"{where}.transform.twist: a MeshLab filter script can twist a segment, not a {c.kind} "
            "(the frame of the closest chord is not a muparser expression)"
        )
    a, d = np.asarray(c.start), np.asarray(c.end) - np.asarray(c.start)
    L2 = float(d @ d)
    k = d / math.sqrt(L2)
    # T(P) - P = A (W(P) - P) + M P + const, W(P) - P = (cos t - 1) Q v + sin t K v, v = P - a
    Q = A @ (np.eye(3) - np.outer(k, k))
    K = A @ np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    u = _lin([(float(d[j] / L2), X[j]) for j in range(3)], -float(a @ d) / L2)
    out["theta"] = f"{_n(math.radians(tr.twist))}*max(0,min(1,{u}))"
    out["delta"] = [
        "(cos({t})-1)*"
        + _lin([(float(Q[i, j]), X[j]) for j in range(3)], -float(Q[i] @ a))
        + "+sin({t})*"
        + _lin([(float(K[i, j]), X[j]) for j in range(3)], -float(K[i] @ a))
        + "+"
        + delta[i]
        for i in range(3)
    ]
    return out


def _plain(value: Any) -> Any:
    """numpy arrays and scalars to lists and floats."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def mlx_passes(spec: Any, *, selected_only: bool = False) -> tuple[list[tuple[str, str]], tuple[str, str, str]]:
    """The script's computation: register passes and the final coordinate functions.

    Parameters
    ----------
    spec : dict, str, os.PathLike or Deformer
        A deformation spec (dict or path of a ``.json``/``.toml`` file) or a
        :class:`metadeform.Deformer`.
    selected_only : bool
        The script moves only the selected vertices (see :func:`mlx_text`): a base is then written
        into the coordinate functions (see :func:`mlx_matrix`).

    Returns
    -------
    passes : list of (str, str)
        ``(attribute name, muparser expression)`` in order, each one
        ``compute_new_custom_scalar_attribute_per_vertex`` call.
    coords : (str, str, str)
        The ``x``, ``y``, ``z`` functions of the final ``compute_coord_by_function``; with a base
        applied by the matrix filter (:func:`mlx_matrix`), they add A^-1 times the displacement.

    Raises
    ------
    SpecError
        If the spec is invalid or a constraint cannot be expressed with MeshLab's filters.
    """
    passes, coords, _ = _program(spec, selected_only)
    return passes, coords


def mlx_matrix(spec: Any, *, selected_only: bool = False) -> Any:
    """The matrix of MeshLab's matrix filter that the script applies after its coordinate pass:
    the spec's base rounded to single precision (MeshLab reads a script's matrix as float); the
    coordinate pass makes up the difference in double precision.

    Parameters
    ----------
    spec : dict, str, os.PathLike or Deformer
        As for :func:`mlx_passes`.
    selected_only : bool
        As for :func:`mlx_passes`.

    Returns
    -------
    (4, 4) float64 ndarray or None
        The spec's base (:func:`metadeform.spec.spec_base`) in float32 values; None without a
        base, and with a mask or ``selected_only`` (MeshLab's matrix filter moves every vertex: the
        base is then in the coordinate functions).
    """
    return _program(spec, selected_only)[2]


def _base_of(spec: Any) -> Any:
    """The base's 4x4 matrix of a spec or a Deformer (None: none, or the identity)."""
    import numpy as np

    from .deformer import Deformer
    from .spec import load_spec, spec_base

    M = spec.base if isinstance(spec, Deformer) else spec_base(load_spec(spec))
    return None if M is None or np.array_equal(M, np.eye(4)) else M


def _program(spec: Any, selected_only: bool) -> tuple[list[tuple[str, str]], tuple[str, str, str], Any]:
    """(register passes, coordinate functions, the matrix filter's matrix or None)."""
    import numpy as np

    constraints = _constraint_dicts(spec)

    prog = _Program()
    pending: list[tuple[str, list[float]]] = []  # (weight register, offset)
    moved: list[tuple[str, list[str]]] = []  # (weight register, T(P) - P) of transform constraints
    started = [False, False, False]

    def accumulate() -> None:
        for k, reg in enumerate(("md_dx", "md_dy", "md_dz")):
            terms = [(off[k], w) for w, off in pending]
            parts = [] if all(c == 0.0 for c, _ in terms) else [_lin(terms)]
            parts += [f"{w}*({delta[k]})" for w, delta in moved if delta[k] != "0"]
            if not parts:
                continue
            expr = "+".join(parts)
            prog.set(reg, f"{reg}+{expr}" if started[k] else expr)
            started[k] = True
        pending.clear()
        moved.clear()

    for i, c in enumerate(constraints):
        where = f"constraints[{i}]"
        offset = _vec(c.get("offset", [0.0, 0.0, 0.0]), f"{where}.offset")
        tr = c.get("_transform")
        if offset == [0.0, 0.0, 0.0] and tr is None:
            continue
        r, ru = _distance(prog, c, where)
        n = len(pending) + len(moved)
        reg = f"md_w{n}"
        prog.set(reg, _weight(r, ru, c.get("potential"), where))
        if tr is None:
            pending.append((reg, offset))
        else:  # f (T(P) - P); a twist's angle in its own register md_t<n>
            if tr["theta"] is not None:
                prog.set(f"md_t{n}", tr["theta"])
            moved.append((reg, [e.replace("{t}", f"md_t{n}") for e in tr["delta"]]))
        if len(pending) + len(moved) == N_WEIGHT_REGISTERS:
            accumulate()
    accumulate()
    cond = _mask_condition(spec)
    regs = ("md_dx", "md_dy", "md_dz")
    base = _base_of(spec)
    matrix = None
    if base is not None and cond is None and not selected_only:
        with np.errstate(over="ignore"):
            matrix = base.astype(np.float32).astype(np.float64)  # what MeshLab reads (single precision)
        if not np.isfinite(matrix).all():  # beyond float32's range: in the coordinate functions
            matrix = None
    if matrix is not None:
        # the matrix filter F (X) = A_f X + t_f follows: the coordinate pass leaves
        # X = A_f^-1 (A P + t - t_f + d), so that F (X) = B(P) + d in double precision
        inv = np.linalg.inv(matrix[:3, :3])
        exact = bool((matrix == base).all())
        G = np.eye(3) if exact else inv @ base[:3, :3]
        h = np.zeros(3) if exact else inv @ (base[:3, 3] - matrix[:3, 3])
    new: list[str] = []
    for k, v in enumerate("xyz"):
        if matrix is not None:
            terms = [(float(G[k, j]), "xyz"[j]) for j in range(3)]
            terms += [(float(inv[k, j]), regs[j]) for j in range(3) if started[j]]
            expr = _lin(terms, float(h[k]))
            new.append(v if expr == f"({v})" else expr)
            continue
        fn = _lin([(float(base[k, j]), "xyz"[j]) for j in range(3)], float(base[k, 3])) if base is not None else v
        if started[k]:
            fn = f"{fn}+{regs[k]}"
        new.append(fn if cond is None or fn == v else f"({cond})?({fn}):{v}")
    coords = tuple(new)
    return prog.passes, coords, matrix  # type: ignore[return-value]


#: Per-vertex attributes a spec's mask may test in a script: their muparser variables.
MASK_VARIABLES = {"quality": "q", "red": "r", "green": "g", "blue": "b", "alpha": "a"}


def _mask_condition(spec: Any) -> str | None:
    """The spec's mask (metadeform.mask) as a muparser condition on the vertex's variables."""
    from .deformer import Deformer
    from .mask import parse_mask
    from .spec import load_spec

    mask = spec.mask if isinstance(spec, Deformer) else parse_mask(load_spec(spec).get("mask"))
    if mask is None:
        return None
    var = MASK_VARIABLES.get(mask.attribute)
    if var is None:
        raise SpecError(
            f"mask.attribute: a MeshLab filter script can test {', '.join(MASK_VARIABLES)}, "
            f"not {mask.attribute!r} (select the vertices in MeshLab and use --selected-only)"
        )
    tests = []
    if mask.values is not None:
        tests.append("(" + "||".join(f"{var}=={_n(v)}" for v in mask.values) + ")")
    if mask.min is not None:
        tests.append(f"{var}>={_n(mask.min)}")
    if mask.max is not None:
        tests.append(f"{var}<={_n(mask.max)}")
    return "&&".join(tests)


def _param(param: Param, value: str) -> str:
    return (
        f"  <Param type={quoteattr(param.type)} name={quoteattr(param.name)} value={quoteattr(value)} "
        f"description={quoteattr(param.description)} tooltip={quoteattr(param.tooltip)}/>\n"
    )


def mlx_text(spec: Any, *, meshlab: str | None = None, selected_only: bool = False) -> str:
    """The MeshLab filter script (``.mlx`` XML text) performing the deformation.

    Parameters
    ----------
    spec : dict, str, os.PathLike or Deformer
        A deformation spec (dict or path of a ``.json``/``.toml`` file) or a
        :class:`metadeform.Deformer`.
    meshlab : str, optional
        The MeshLab version that will run the script (``"2020.09"``, ``"2022.02"``, ...): its filter
        names and parameters are used (:data:`metadeform._meshlab_versions.RELEASES`). Default: the
        newest, which is what pymeshlab runs. ``"auto"`` reads the version of the installed
        pymeshlab or ``meshlabserver``.
    selected_only : bool
        If True only the selected vertices move (the coordinate filter's *only on selection*); if
        no vertex is selected MeshLab uses the vertices of the selected faces, and with no
        selection at all it refuses to apply the script.

    Returns
    -------
    str
        The script. Apply it in MeshLab (*Filters > Show current filter script > Open script >
        Apply*), with ``meshlabserver -i in.ply -o out.ply -s script.mlx`` (MeshLab 2020.09) or with
        ``pymeshlab.MeshSet.load_filter_script(path)`` and ``apply_filter_script()``; it deforms the
        current mesh in world units, keeping its faces, colors, quality and selection, and leaves
        ``md_*`` custom attributes behind.

    Raises
    ------
    SpecError
        If the spec is invalid or names a kind MeshLab cannot express, e.g.
        ``constraints[3] (bezier): cannot be expressed as a MeshLab filter script``, or if the
        version cannot express ``selected_only``.
    InputError
        If ``meshlab`` is no version of the table (older than 2020.09, or not a version), or
        ``"auto"`` finds no MeshLab (or two that need different scripts).
    """
    row = release(meshlab)
    named = meshlab if meshlab and meshlab.strip().lower() not in ("auto", "newest", "latest") else row.version
    selection = require_selection(row, named) if selected_only else row.selection_param
    passes, coords, matrix = _program(spec, selected_only)
    name_param, expr_param = row.attribute_params
    out = ["<!DOCTYPE FilterScript>\n<FilterScript>\n"]
    for reg, expr in passes:
        out.append(f" <filter name={quoteattr(row.attribute_filter)}>\n")
        out.append(_param(name_param, reg))
        out.append(_param(expr_param, expr))
        out.append(" </filter>\n")
    out.append(f" <filter name={quoteattr(row.coord_filter)}>\n")
    for param, expr in zip(row.coord_params, coords):
        out.append(_param(param, expr))
    if selection is not None:
        out.append(_param(selection, "true" if selected_only else "false"))
    out.append(" </filter>\n")
    if matrix is not None:
        out.append(f" <filter name={quoteattr(MATRIX_FILTER)}>\n")
        vals = " ".join(f'val{k}="{_n(v).strip("()")}"' for k, v in enumerate(matrix.reshape(-1)))  # row-major
        out.append(f'  <Param type="RichMatrix44f" name="TransformMatrix" {vals} description="" tooltip=""/>\n')
        for (name, description, tooltip), value in zip(_MATRIX_PARAMS, ("false", "true", "false")):
            out.append(_param(Param(name, "RichBool", description, tooltip), value))
        out.append(" </filter>\n")
    out.append("</FilterScript>\n")
    return "".join(out)


def write_mlx(
    spec_or_deformer: Any, path: str | os.PathLike, *, meshlab: str | None = None, selected_only: bool = False
) -> Path:
    """Write the MeshLab filter script of a deformation to ``path`` (atomically).

    Parameters
    ----------
    spec_or_deformer : dict, str, os.PathLike or Deformer
        A deformation spec (dict or path of a ``.json``/``.toml`` file) or a
        :class:`metadeform.Deformer`.
    path : str or os.PathLike
        Output ``.mlx`` file. Written to a temporary file in the same directory and renamed.
    meshlab : str, optional
        The MeshLab version that will run it (default: the newest; ``"auto"``: the installed one);
        see :func:`mlx_text`.
    selected_only : bool
        Move only the selected vertices; see :func:`mlx_text`.

    Returns
    -------
    pathlib.Path
        The written path.

    Raises
    ------
    SpecError
        See :func:`mlx_text`.
    InputError
        If the file cannot be created (missing directory, no permission), or see :func:`mlx_text`.
    """
    text = mlx_text(spec_or_deformer, meshlab=meshlab, selected_only=selected_only)
    target = Path(path)
    with atomic_output(target, "w") as fh:
        fh.write(text)
    return target
