"""Deformation specs: load JSON or TOML, check, and build constraints; errors name the spec path.

The format (documented in README.md and described by ``schema.json``, printed by
``metadeform schema``)::

    {"description": "optional text",
     "model": "optional: the model the spec is made for (e.g. \"cow\")",
     "constraints": [{"kind": "point", "center": [0, 0, 0], "radius": 1.0, "offset": [0, 0, 0.5]},
                     ...]}

TOML uses ``[[constraints]]`` tables with the same keys. Unknown keys are errors.
"""

from __future__ import annotations

import difflib
import json
import os
import tomllib
from importlib import resources
from typing import Any

from ._arrays import as_scalar
from .constraints import KINDS, Constraint, spec_base_dir
from .errors import FormatError, SpecError
from .mask import parse_mask

__all__ = [
    "load_spec",
    "parse_constraints",
    "schema",
    "spec_dir",
    "animation_frames",
    "load_animation",
    "animation_times",
    "TOP_LEVEL_KEYS",
    "spec_crs",
    "write_spec",
    "Keyed",
    "keyed_values",
    "key_range",
    "key_times",
    "spec_at",
    "frame_times",
]

#: Values of the spec's ``"solve"`` key (see :mod:`metadeform.solve`).
SOLVE_MODES = ("exact",)
TOP_LEVEL_KEYS = ("constraints", "description", "model", "$schema", "solve", "mask", "crs")


def schema() -> dict:
    """The JSON Schema of the spec format (``metadeform/schema.json``)."""
    return json.loads(resources.files("metadeform").joinpath("schema.json").read_text(encoding="utf-8"))


def spec_dir(source: Any) -> str | None:
    """The directory of a spec file (None for a dict)."""
    if isinstance(source, (str, os.PathLike)):
        return os.path.dirname(os.path.abspath(os.fspath(source)))
    return None


def load_spec(source: Any) -> dict:
    """Read a spec from a dict, or a ``.json`` / ``.toml`` file path.

    Parameters
    ----------
    source : dict or str or os.PathLike
        The spec itself, or the path of a JSON or TOML file.

    Returns
    -------
    dict
        The spec, as read (not yet checked: see :func:`parse_constraints`).
    """
    if isinstance(source, dict):
        return source
    if not isinstance(source, (str, os.PathLike)):
        raise SpecError(f"spec: expected a dict or the path of a .json or .toml file, got {type(source).__name__}")
    path = os.fspath(source)
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".json", ".toml"):
        raise FormatError(f"{path}: spec files must end in .json or .toml")
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise FormatError(f"{path}: cannot read spec file ({exc.strerror or exc})") from None
    try:
        if ext == ".json":
            spec = json.loads(data.decode("utf-8"))
        else:
            spec = tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise FormatError(f"{path}: not a text file (UTF-8)") from None
    except json.JSONDecodeError as exc:
        raise FormatError(f"{path}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except ValueError as exc:  # tomllib.TOMLDecodeError
        raise FormatError(f"{path}: invalid TOML: {exc}") from None
    if not isinstance(spec, dict):
        raise SpecError(f"{path}: the spec must be an object with a 'constraints' list")
    return spec


def parse_constraints(spec: dict, base_dir: str | os.PathLike | None = None) -> list[Constraint]:
    """Check a spec and build its constraints.

    Parameters
    ----------
    spec : dict
        A spec (see the module docstring).
    base_dir : path, optional
        Directory that relative file paths in the spec (mesh, points, vdb constraints) are
        resolved against; the current directory by default.

    Returns
    -------
    list of Constraint

    Raises
    ------
    SpecError
        Naming the spec path and the problem, e.g. ``constraints[2].radius: must be > 0, got -1``.
    """
    if not isinstance(spec, dict):
        raise SpecError(f"spec: expected an object with a 'constraints' list, got {type(spec).__name__}")
    for key in spec:
        if key not in TOP_LEVEL_KEYS:
            close = difflib.get_close_matches(str(key), TOP_LEVEL_KEYS, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise SpecError(f"spec: unknown key '{key}'{hint}; allowed: {', '.join(TOP_LEVEL_KEYS)}")
    if "constraints" not in spec:
        raise SpecError("spec.constraints: is required (a list of constraints)")
    for key in ("description", "model"):
        if key in spec and not isinstance(spec[key], str):
            raise SpecError(f"spec.{key}: must be a string, got {type(spec[key]).__name__}")
    items = spec["constraints"]
    if not isinstance(items, list):
        raise SpecError(f"constraints: expected a list, got {type(items).__name__}")
    if keyed_values(spec):  # a keyed spec (an animation): checked at every key time, built at t0
        _check_key_times(spec, base_dir)
        return parse_constraints(spec_at(spec, key_times(spec)[0]), base_dir=base_dir)
    solve = spec.get("solve")
    if solve is not None and solve not in SOLVE_MODES:
        raise SpecError(f"spec.solve: expected one of {', '.join(map(repr, SOLVE_MODES))}, got {solve!r}")
    if spec.get("mask") is not None:
        parse_mask(spec["mask"])
    spec_crs(spec)
    with spec_base_dir(None if base_dir is None else os.fspath(base_dir)):
        built = [_parse_one(item, i) for i, item in enumerate(items)]
    if solve == "exact":  # effective offsets (metadeform.solve)
        from .solve import solve_exact

        built = list(solve_exact(built).constraints)
    return built


def spec_crs(spec: dict) -> Any:
    """The spec's ``"crs"`` (:class:`metadeform.crs.FileCrs`), or None when it has none.

    A spec with ``"crs"`` (any input pyproj takes: ``"EPSG:32615"``, ``"EPSG:6588+6360"``, WKT,
    a PROJ string, an EPSG code) gives its coordinates, radii and offsets in that CRS and its
    units; files are transformed into it and back (:mod:`metadeform.crs`).

    Raises
    ------
    SpecError
        ``crs: ...``: not a CRS pyproj understands, or one whose x and y are not lengths (a
        geographic CRS in degrees, a vertical CRS).
    """
    value = spec.get("crs") if isinstance(spec, dict) else None
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (str, int)):
        raise SpecError(f"crs: expected a CRS as a string ('EPSG:32615', WKT) or an EPSG code, got {value!r}")
    from .crs import parse_crs

    fc = parse_crs(value, "crs")
    if fc.geographic:
        raise SpecError(
            f"crs: {fc.label} is geographic (degrees), and a spec's radii and offsets are lengths; "
            "give a projected CRS (e.g. the file's UTM zone)"
        )
    return fc


def write_spec(spec: dict, path: str | os.PathLike) -> str:
    """Write a spec as JSON (indented), atomically (a temporary file renamed onto ``path``).

    Returns
    -------
    str
        ``path``.
    """
    from .io._atomic import atomic_output

    with atomic_output(path, "w") as fh:
        json.dump(spec, fh, indent=2)
        fh.write("\n")
    return os.fspath(path)


def _parse_one(item: Any, i: int) -> Constraint:
    path = f"constraints[{i}]"
    if not isinstance(item, dict):
        raise SpecError(f"{path}: expected an object with a 'kind', got {type(item).__name__}")
    kind = item.get("kind")
    if kind is None:
        raise SpecError(f"{path}.kind: is required; one of {', '.join(KINDS)}")
    if not isinstance(kind, str) or kind not in KINDS:
        close = difflib.get_close_matches(str(kind), list(KINDS), n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise SpecError(f"{path}.kind: unknown kind {kind!r}{hint}; one of {', '.join(KINDS)}")
    return KINDS[kind].from_dict(item, path)


# -- keyed (animated) values ------------------------------------------------------------------
#: Keys of a keyed value.
KEYED_KEYS = ("keys", "interp")
#: Interpolations of a keyed value.
INTERPS = ("linear", "cubic")
#: Fields that are never keyed (names, modes, file paths, indices, flags), wherever they are.
UNKEYABLE = ("kind", "path", "grid", "mode", "exact", "faces", "description", "model", "$schema")


def _is_keyed(node: Any) -> bool:
    return isinstance(node, dict) and "keys" in node


class Keyed:
    """One keyed value of a spec: ``{"keys": [[t0, v0], [t1, v1], ...], "interp": "linear"}``.

    Parameters
    ----------
    node : dict
        The keyed value as written in the spec.
    path : str
        Its spec path (``constraints[0].offset``), for errors.

    Attributes
    ----------
    times : (K,) float64 ndarray
        Key times, strictly increasing (any unit; frames are spread over them).
    values : (K, ...) float64 ndarray
        Key values, all of one shape (a number, a vector, a list of points).
    interp : str
        ``"linear"`` or ``"cubic"`` (Hermite with Catmull-Rom tangents: the curve passes through
        every key, with a continuous first derivative).
    """

    def __init__(self, node: dict, path: str):
        import numpy as np

        for key in node:
            if key not in KEYED_KEYS:
                raise SpecError(f"{path}: unknown key '{key}' in a keyed value; allowed: {', '.join(KEYED_KEYS)}")
        self.path = path
        self.interp = node.get("interp", "linear")
        if self.interp not in INTERPS:
            raise SpecError(f"{path}.interp: expected one of {', '.join(INTERPS)}, got {self.interp!r}")
        keys = node["keys"]
        if not isinstance(keys, list) or not keys:
            raise SpecError(f"{path}.keys: expected a non-empty list of [time, value], got {keys!r}")
        times: list[float] = []
        values: list[Any] = []
        shape = None
        for j, key in enumerate(keys):
            where = f"{path}.keys[{j}]"
            if not (isinstance(key, list) and len(key) == 2):
                raise SpecError(f"{where}: expected [time, value], got {key!r}")
            t, v = key
            try:
                as_scalar(t, f"{where}[0]")
            except SpecError:
                raise SpecError(f"{where}: the time must be a finite number, got {t!r}") from None
            if not _numeric(v):
                raise SpecError(
                    f"{where}: a keyed value must be a number or a (nested) list of numbers, got {v!r}; "
                    "only numeric fields can be keyed"
                )
            try:
                arr = np.asarray(v, dtype=np.float64)
            except (ValueError, OverflowError):  # ragged lists, integers beyond float64
                raise SpecError(
                    f"{where}: the value must be a number or nested lists of numbers of one shape, "
                    f"within float64's range, got {v!r}"
                ) from None
            if shape is not None and arr.shape != shape:
                raise SpecError(f"{where}: value of shape {list(arr.shape)}, but keys[0] has shape {list(shape)}")
            if not np.isfinite(arr).all():
                raise SpecError(f"{where}: the value must be finite, got {v!r}")
            if times and t <= times[-1]:
                raise SpecError(f"{where}: key times must increase, got {t!r} after {times[-1]!r}")
            shape = arr.shape
            times.append(float(t))
            values.append(arr)
        self.times = np.asarray(times, dtype=np.float64)
        self.values = np.stack(values)

    def __call__(self, t: float) -> Any:
        """The value at time ``t`` (held before the first key and after the last), as the spec
        writes it (a float or nested lists of floats)."""
        import numpy as np

        ts, vs = self.times, self.values
        if len(ts) == 1 or t <= ts[0]:
            return vs[0].tolist()
        if t >= ts[-1]:
            return vs[-1].tolist()
        k = int(np.searchsorted(ts, t, side="right")) - 1
        h = ts[k + 1] - ts[k]
        s = (t - ts[k]) / h
        if self.interp == "linear":
            return ((1.0 - s) * vs[k] + s * vs[k + 1]).tolist()
        m0, m1 = self._tangent(k), self._tangent(k + 1)
        h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
        h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
        return (h00 * vs[k] + h10 * h * m0 + h01 * vs[k + 1] + h11 * h * m1).tolist()

    def _tangent(self, k: int) -> Any:
        """Catmull-Rom tangent dv/dt at key k (one-sided at the ends)."""
        ts, vs = self.times, self.values
        lo, hi = max(k - 1, 0), min(k + 1, len(ts) - 1)
        return (vs[hi] - vs[lo]) / (ts[hi] - ts[lo])


def _numeric(v: Any) -> bool:
    if isinstance(v, bool):
        return False
    if isinstance(v, (int, float)):
        return True
    return isinstance(v, list) and len(v) > 0 and all(_numeric(x) for x in v)


def keyed_values(spec: dict) -> dict[str, Keyed]:
    """The keyed values of a spec, by spec path, checked.

    Any numeric field, anywhere in a constraint entry (nested objects and single components of
    vectors included), may be keyed; :data:`UNKEYABLE` fields and non-numeric values may not.

    Parameters
    ----------
    spec : dict

    Returns
    -------
    dict of str to Keyed
        Empty for a plain spec.

    Raises
    ------
    SpecError
        Naming the keyed value's spec path, e.g. ``constraints[0].kind: cannot be keyed``.
    """
    found: dict[str, Keyed] = {}

    def walk(node: Any, path: str, name: str | None) -> None:
        if _is_keyed(node):
            if name in UNKEYABLE:
                raise SpecError(f"{path}: cannot be keyed (only numeric fields can: offset, radius, positions, ...)")
            found[path] = Keyed(node, path)
        elif isinstance(node, dict):
            for key, value in node.items():
                walk(value, f"{path}.{key}" if path else str(key), str(key))
        elif isinstance(node, list):
            for j, value in enumerate(node):
                walk(value, f"{path}[{j}]", name)

    for key, value in spec.items():
        walk(value, "spec." + str(key) if key != "constraints" else "constraints", str(key))
    return found


def key_range(spec: dict) -> tuple[float, float] | None:
    """(t0, t_last): the first and the last key time over the spec's keyed values (None if none)."""
    keyed = keyed_values(spec)
    if not keyed:
        return None
    return min(float(k.times[0]) for k in keyed.values()), max(float(k.times[-1]) for k in keyed.values())


def key_times(spec: dict) -> list[float]:
    """Every key time of the spec, sorted, without repeats (empty for a plain spec)."""
    return sorted({float(t) for k in keyed_values(spec).values() for t in k.times})


def spec_at(spec: dict, t: float) -> dict:
    """The spec at time ``t``: a copy with every keyed value replaced by its value at ``t``.

    Parameters
    ----------
    spec : dict
        A spec, keyed or not (a plain spec is returned as a copy).
    t : float
        Time, in the unit of the key times.

    Returns
    -------
    dict
        A plain spec (no keyed value left).
    """

    def at(node: Any, path: str) -> Any:
        if _is_keyed(node):
            return Keyed(node, path)(t)
        if isinstance(node, dict):
            return {key: at(value, f"{path}.{key}") for key, value in node.items()}
        if isinstance(node, list):
            return [at(value, f"{path}[{j}]") for j, value in enumerate(node)]
        return node

    keyed_values(spec)  # check first: errors name the keyed value
    return {key: at(value, "constraints" if key == "constraints" else f"spec.{key}") for key, value in spec.items()}


def frame_times(spec: dict, frames: int) -> list[float]:
    """The times of ``frames`` frames: frame k at t0 + k (t_last - t0) / (frames - 1).

    Parameters
    ----------
    spec : dict
        A keyed spec (a plain spec has every frame at time 0).
    frames : int
        Number of frames, >= 1 (one frame: t0).

    Returns
    -------
    list of float
    """
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 1:
        raise SpecError(f"frames: expected an integer >= 1, got {frames!r}")
    span = key_range(spec) or (0.0, 0.0)
    t0, t1 = span
    if frames == 1:
        return [t0]
    return [t0 + k * (t1 - t0) / (frames - 1) for k in range(frames)]


def _check_key_times(spec: dict, base_dir: str | os.PathLike | None) -> None:
    """Build the constraints at every key time, so that every key value is checked."""
    for t in key_times(spec):
        try:
            parse_constraints(spec_at(spec, t), base_dir=base_dir)
        except SpecError as exc:
            raise SpecError(f"{exc} (in the spec at key time t = {t:g})") from None


def _legacy_animation(doc: dict, base_dir: str | None) -> dict:
    """A keyed spec from an animation file of the old form (a spec, a constraint, its offsets
    at times 0, 1, 2, ...)."""
    import copy

    for key in ("spec", "offsets"):
        if key not in doc:
            raise SpecError(f"animation.{key}: is required")
    for key in doc:
        if key not in ("spec", "constraint", "offsets", "description"):
            raise SpecError(f"animation: unknown key '{key}'; allowed: spec, constraint, offsets, description")
    ref = doc["spec"]
    if isinstance(ref, str) and base_dir is not None and not os.path.isabs(ref):
        ref = os.path.join(base_dir, ref)
    spec = copy.deepcopy(load_spec(ref))
    items = spec.get("constraints")
    if not isinstance(items, list) or not items:
        raise SpecError("animation.spec: the spec has no constraints to animate")
    index = doc.get("constraint", 0)
    if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < len(items):
        raise SpecError(f"animation.constraint: expected an index 0..{len(items) - 1}, got {index!r}")
    offsets = doc["offsets"]
    if not isinstance(offsets, list) or not offsets:
        raise SpecError("animation.offsets: expected a non-empty list of [dx, dy, dz]")
    for k, off in enumerate(offsets):
        if not (isinstance(off, list) and len(off) == 3):
            raise SpecError(f"animation.offsets[{k}]: expected [dx, dy, dz], got {off!r}")
    items[index]["offset"] = {"keys": [[k, [float(x) for x in off]] for k, off in enumerate(offsets)]}
    return spec


def load_animation(source: Any) -> dict:
    """Read an animation as a keyed spec: a keyed spec as it is, a file of the older form
    (``spec``, ``constraint``, ``offsets``) with that constraint's offset keyed at times 0, 1, 2, ...

    Parameters
    ----------
    source : dict or str or os.PathLike

    Returns
    -------
    dict
    """
    doc = load_spec(source)
    if "offsets" in doc or ("spec" in doc and "constraints" not in doc):
        doc = _legacy_animation(doc, spec_dir(source))
    return doc


def animation_frames(source: Any, frames: int | None = None) -> list[dict]:
    """The specs of an animation, one per frame.

    An animation is a keyed spec (any numeric field of a constraint written
    ``{"keys": [[t0, v0], [t1, v1], ...], "interp": "linear" | "cubic"}``), or a file of the older
    form that names a spec, the index of a constraint and its offsets (keyed at times 0, 1, 2, ...)::

        {"spec": "fig5_cow_polygon.json", "constraint": 0, "offsets": [[0, 0, 0], [0.1, 0, 0]]}

    Parameters
    ----------
    source : dict or str or os.PathLike
        The animation, or the path of its ``.json`` / ``.toml`` file.
    frames : int, optional
        Number of frames, spread evenly from the first key time to the last (see
        :func:`frame_times`). Default: one frame per key time.

    Returns
    -------
    list of dict
        One plain spec per frame (:func:`spec_at` the frame's time).

    Raises
    ------
    SpecError, FormatError
        Naming the spec path (``constraints[0].radius.keys[1]``, ``animation.offsets[2]``) and
        the problem.
    """
    return animation_times(load_animation(source), frames)[1]


def animation_times(doc: dict, frames: int | None = None) -> tuple[list[float], list[dict]]:
    """The times of an animation's frames and the plain spec at each.

    Parameters
    ----------
    doc : dict
        A keyed spec (see :func:`load_animation`).
    frames : int, optional
        Number of frames, spread evenly from the first key time to the last (:func:`frame_times`);
        default: one frame per key time (one frame, at t = 0, for a plain spec).

    Returns
    -------
    (times, specs)
    """
    times = (key_times(doc) or [0.0]) if frames is None else frame_times(doc, frames)
    return times, [spec_at(doc, t) for t in times]
