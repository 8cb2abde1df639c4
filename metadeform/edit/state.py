"""The editor's state: the spec being edited, its undo and redo, and its validation.

Every change goes through :meth:`EditorState.change`, which checks the whole candidate spec with
the validator of ``metadeform validate`` (:func:`metadeform.spec.parse_constraints`, then the
core's own checks when the :class:`~metadeform.Deformer` is built) and refuses it with the same
message the command line prints (``constraints[0].radius: must be > 0, got -1``). A refused change
leaves the state as it was. Mesh, points and vdb constraints are kept as they were read (their
paths relative to the spec file, as in the file).
"""

from __future__ import annotations

import copy
import os
import threading
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..constraints import KINDS, spec_base_dir
from ..deformer import Deformer
from ..errors import MetadeformError, SpecError
from ..spec import keyed_values, load_spec, parse_constraints, spec_base, write_spec

__all__ = ["EditorState", "Built", "build", "new_entry", "ADD_KINDS", "parse_value"]

#: The kinds the panel adds, in its order.
ADD_KINDS = ("point", "segment", "polyline", "bezier", "polygon", "triangle", "sphere", "box", "capsule")


@dataclass(frozen=True)
class Built:
    """A checked spec: its deformer, its constraints as filled-in spec dicts, its warnings.

    Attributes
    ----------
    deformer : Deformer
    entries : list of dict
        Each constraint's spec dict with the defaults filled in (the spec's own offsets, also
        under ``"solve": "exact"``).
    warnings : list of str
        The deformer's warnings (the fold warning: ``constraints[i] (...): ... can fold space``).
    """

    deformer: Deformer
    entries: list[dict]
    warnings: list[str]


def build(doc: dict, base_dir: str | None) -> Built:
    """Check a spec as ``metadeform validate`` does and build its deformer.

    Parameters
    ----------
    doc : dict
        The spec.
    base_dir : str or None
        The directory relative constraint paths are resolved against (the spec file's).

    Raises
    ------
    MetadeformError
        The message ``metadeform validate`` prints for the same spec (after ``error: ``).
    """
    if keyed_values(doc):
        raise SpecError("spec: keyed (animated) values cannot be edited; take one time with metadeform.spec.spec_at")
    constraints = parse_constraints(doc, base_dir=base_dir)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        deformer = Deformer(constraints, mask=doc.get("mask"), base=spec_base(doc))
    items = doc["constraints"]
    if doc.get("solve") == "exact":  # the effective offsets are the solver's; the panel shows the spec's
        with warnings.catch_warnings(), spec_base_dir(base_dir):
            warnings.simplefilter("ignore")
            entries = [KINDS[e["kind"]].from_dict(e, f"constraints[{i}]").to_dict() for i, e in enumerate(items)]
    else:
        entries = [c.to_dict() for c in constraints]
    for entry, item in zip(entries, items):  # grid kinds: the path as the spec gives it
        if "path" in item:
            entry["path"] = item["path"]
    return Built(deformer, entries, [str(w.message) for w in caught])


def parse_value(text: str) -> Any:
    """A typed field's value: JSON (``0.25``, ``[0, 0, 1]``, ``{"p": 3}``), else the text itself
    (``wyvill``), so that the validator names what is wrong with it."""
    import json

    s = text.strip()
    try:
        return json.loads(s)
    except ValueError:
        return s


def _frame(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors orthogonal to ``up`` and to each other (the ground plane)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(up, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(up, e1)


def new_entry(kind: str, at: Any, radius: float, up: Any = (0.0, 0.0, 1.0)) -> dict:
    """A new constraint of ``kind`` around ``at`` (world units): its geometry a fraction of the
    radius across, in the plane normal to ``up``, its offset 0.3 R along ``up`` (a bump that does
    not fold: |dD| times Wyvill's largest slope is about 0.5).

    Parameters
    ----------
    kind : str
        One of :data:`ADD_KINDS`.
    at : (3,) array_like
        Where it goes, world units.
    radius : float
        Its influence radius R, world units.
    up : (3,) array_like
        The scene's up direction.
    """
    c = np.asarray(at, dtype=np.float64).reshape(3)
    u = np.asarray(up, dtype=np.float64).reshape(3)
    u = u / np.linalg.norm(u)
    e1, e2 = _frame(u)
    R = float(radius)
    h = 0.5 * R

    def pts(*offsets: tuple[float, float]) -> list[list[float]]:
        return [(c + a * h * e1 + b * h * e2).tolist() for a, b in offsets]

    entry: dict[str, Any] = {"kind": kind}
    if kind in ("point", "sphere", "box"):
        entry["center"] = c.tolist()
        if kind == "sphere":
            entry["sphere_radius"] = 0.25 * R
        if kind == "box":
            entry["half_extents"] = [0.25 * R] * 3
    elif kind in ("segment", "capsule"):
        entry["start"], entry["end"] = pts((-1, 0), (1, 0))
        if kind == "capsule":
            entry["capsule_radius"] = 0.125 * R
    elif kind == "polyline":
        entry["points"] = pts((-1, 0), (0, 0.5), (1, 0))
    elif kind == "bezier":
        entry["control_points"] = pts((-1, 0), (0, 1), (1, 0))
    elif kind == "polygon":
        entry["vertices"] = pts((-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5))
    elif kind == "triangle":
        entry["vertices"] = pts((-0.5, -0.5), (0.5, -0.5), (0, 0.5))
    else:
        raise SpecError(f"kind: the editor adds one of {', '.join(ADD_KINDS)}, got {kind!r}")
    entry["radius"] = R
    entry["offset"] = (0.3 * R * u).tolist()
    return entry


class EditorState:
    """The spec being edited, its undo and redo.

    Parameters
    ----------
    spec : dict, path or None
        The spec to start from (a ``.json`` / ``.toml`` file or a dict); None: no constraints.
    base_dir : str, optional
        Where relative constraint paths are resolved (default: the spec file's directory).

    Raises
    ------
    MetadeformError
        The spec cannot be read or is not valid (the message ``metadeform validate`` prints).
    """

    def __init__(self, spec: Any = None, base_dir: str | None = None):
        if base_dir is None and isinstance(spec, (str, os.PathLike)):
            base_dir = os.path.dirname(os.path.abspath(os.fspath(spec)))
        doc = copy.deepcopy(load_spec(spec)) if spec is not None else {"constraints": []}
        self.base_dir = base_dir
        self.built = build(doc, base_dir)
        self._doc = doc
        self._undo: list[tuple[dict, str | None]] = []
        self._redo: list[dict] = []
        self._tag: str | None = None
        self.lock = threading.RLock()

    # -- reading ---------------------------------------------------------------------------------
    @property
    def doc(self) -> dict:
        """The spec as it stands (a copy)."""
        return copy.deepcopy(self._doc)

    def __len__(self) -> int:
        return len(self._doc["constraints"])

    def entry(self, i: int) -> dict:
        """Constraint ``i``'s spec dict, defaults filled in (a copy)."""
        return copy.deepcopy(self.built.entries[i])

    @property
    def can_undo(self) -> bool:
        return bool(self._undo)

    @property
    def can_redo(self) -> bool:
        return bool(self._redo)

    # -- changing --------------------------------------------------------------------------------
    def change(self, edit: Callable[[dict], None], tag: str | None = None) -> str | None:
        """Apply ``edit`` to a copy of the spec; keep it if the spec stays valid.

        Parameters
        ----------
        edit : callable
            Changes the spec dict it is given, in place.
        tag : str, optional
            Consecutive changes with the same tag (a drag, the keystrokes into one field) are one
            step of undo.

        Returns
        -------
        str or None
            None when the change was made; else the validator's message, and nothing changed.
        """
        with self.lock:
            doc = copy.deepcopy(self._doc)
            try:
                edit(doc)
                built = build(doc, self.base_dir)
            except MetadeformError as exc:
                return str(exc)
            except (TypeError, ValueError, KeyError, IndexError) as exc:  # a structural edit gone wrong
                return f"spec: {exc}"
            if tag is None or tag != self._tag or not self._undo:
                self._undo.append((self._doc, tag))
            self._tag = tag
            self._redo.clear()
            self._doc, self.built = doc, built
            return None

    def set_field(self, i: int, key: str, value: Any, tag: str | None = None) -> str | None:
        """Set field ``key`` of constraint ``i`` (``radius``, ``offset``, ``center``, ...; a
        position list's row as ``"vertices[2]"``) to ``value``; see :meth:`change`."""

        def edit(doc: dict) -> None:
            entry = doc["constraints"][i]
            if key.endswith("]"):
                name, row = key[:-1].split("[")
                rows = [list(r) for r in self.entry(i)[name]]
                rows[int(row)] = value
                entry[name] = rows
            else:
                entry[key] = value

        return self.change(edit, tag)

    def add(self, entry: dict) -> str | None:
        """Append a constraint (see :func:`new_entry`); see :meth:`change`."""
        return self.change(lambda doc: doc["constraints"].append(copy.deepcopy(entry)))

    def remove(self, i: int) -> str | None:
        """Remove constraint ``i``; see :meth:`change`."""
        return self.change(lambda doc: doc["constraints"].pop(i))

    def replace(self, doc: dict, tag: str | None = None) -> str | None:
        """Replace the whole spec; see :meth:`change`."""
        new = copy.deepcopy(doc)

        def edit(d: dict) -> None:
            d.clear()
            d.update(new)

        return self.change(edit, tag)

    def undo(self) -> bool:
        """Go back one step; False when there is none."""
        with self.lock:
            if not self._undo:
                return False
            doc, _ = self._undo.pop()
            self._redo.append(self._doc)
            self._doc, self.built, self._tag = doc, build(doc, self.base_dir), None
            return True

    def redo(self) -> bool:
        """Go forward one step; False when there is none."""
        with self.lock:
            if not self._redo:
                return False
            doc = self._redo.pop()
            self._undo.append((self._doc, None))
            self._doc, self.built, self._tag = doc, build(doc, self.base_dir), None
            return True

    def end_gesture(self) -> None:
        """The next change starts a new step of undo, whatever its tag."""
        with self.lock:
            self._tag = None

    def save(self, path: str | os.PathLike) -> str:
        """Write the spec to ``path`` as JSON, checked once more, atomically.

        Relative constraint paths (mesh, points, vdb) are rewritten relative to ``path``'s
        directory when it is not the spec's.

        Returns
        -------
        str
            ``path``.
        """
        with self.lock:
            build(self._doc, self.base_dir)
            doc = copy.deepcopy(self._doc)
            out_dir = os.path.dirname(os.path.abspath(os.fspath(path)))
            base = os.path.abspath(self.base_dir or os.getcwd())
            if out_dir != base:
                for entry in doc["constraints"]:
                    p = entry.get("path")
                    if isinstance(p, str) and not os.path.isabs(p):
                        entry["path"] = os.path.relpath(os.path.join(base, p), out_dir)
            return write_spec(doc, path)
