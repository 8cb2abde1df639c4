"""Deformation specs: load JSON or TOML, check, and build constraints; errors name the spec path.

The format (documented in README.md and described by ``schema.json``, printed by
``metadeform schema``)::

    {"description": "optional text",
     "model": "optional: the model the spec is made for (e.g. \"cow\")",
     "constraints": [{"kind": "point", "center": [0, 0, 0], "radius": 1.0, "offset": [0, 0, 0.5]},
                     ...],
     "base": {"translate": [0, 0, 0.2]}}

``"base"`` is optional: the global affine part B of the warp, Deform(P) = B(P) + sum_i
dD_i f(r(P, C_i), R_i) (:func:`spec_base`, :func:`metadeform.transform.parse_base`).

TOML uses ``[[constraints]]`` tables with the same keys. Unknown keys are errors.

A spec file is bounded before it is parsed: at most :data:`MAX_SPEC_SIZE` bytes (64 MiB, checked
from the file's size before it is read; the environment variable ``METADEFORM_MAX_SPEC_SIZE``
raises it, in bytes or with a K, M or G suffix), arrays and objects nested at most
:data:`MAX_SPEC_DEPTH` levels deep, and each key given once per object (JSON parsers keep the last
value of a key given twice; a spec refuses it, naming the key and where it is). Only a regular
file is read (a FIFO or a device is refused, never opened for reading).
"""

from __future__ import annotations

import difflib
import json
import os
import re
import tomllib
from importlib import resources
from typing import Any

from ._arrays import as_scalar
from .constraints import KINDS, Constraint, spec_base_dir
from .errors import FormatError, InputError, SpecError
from .io._regular import open_regular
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
    "spec_base",
    "write_spec",
    "Keyed",
    "keyed_values",
    "key_range",
    "key_times",
    "spec_at",
    "frame_times",
    "MAX_SPEC_SIZE",
    "MAX_SPEC_DEPTH",
    "max_spec_size",
]

#: Values of the spec's ``"solve"`` key (see :mod:`metadeform.solve`).
SOLVE_MODES = ("exact",)
TOP_LEVEL_KEYS = ("constraints", "description", "model", "$schema", "solve", "mask", "crs", "base")
#: The largest spec file read by default, bytes (64 MiB); see :func:`max_spec_size`.
MAX_SPEC_SIZE = 64 << 20
#: The environment variable that sets another limit (``200M``, ``1G``, ``100000000``).
SPEC_SIZE_ENV = "METADEFORM_MAX_SPEC_SIZE"
#: Levels of arrays and objects within each other a spec file may have (the spec itself is 1).
MAX_SPEC_DEPTH = 64
_UNITS = {"": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}


def schema() -> dict:
    """The JSON Schema of the spec format (``metadeform/schema.json``)."""
    return json.loads(resources.files("metadeform").joinpath("schema.json").read_text(encoding="utf-8"))


def spec_dir(source: Any) -> str | None:
    """The directory of a spec file (None for a dict)."""
    if isinstance(source, (str, os.PathLike)):
        return os.path.dirname(os.path.abspath(os.fspath(source)))
    return None


def max_spec_size() -> int:
    """The largest spec file :func:`load_spec` reads, bytes: ``METADEFORM_MAX_SPEC_SIZE`` (bytes, or
    a number with a K, M, G or T suffix, powers of 1024: ``200M``) or :data:`MAX_SPEC_SIZE`.

    Raises
    ------
    InputError
        The variable is set to something that is not a size.
    """
    text = os.environ.get(SPEC_SIZE_ENV, "").strip()
    if not text:
        return MAX_SPEC_SIZE
    m = re.fullmatch(r"(\d+(?:\.\d*)?)\s*([KMGT]?)(?:i?B)?", text, re.IGNORECASE)
    if m is None or float(m.group(1)) * _UNITS[m.group(2).upper()] < 1:
        raise InputError(f"{SPEC_SIZE_ENV}: expected a size in bytes, or with K, M or G (200M), got {text!r}")
    return int(float(m.group(1)) * _UNITS[m.group(2).upper()])


def _size(n: int) -> str:
    """``67108864 bytes (64 MiB)``; small sizes in bytes alone."""
    return f"{n} bytes ({n / (1 << 20):.4g} MiB)" if n >= 1 << 20 else f"{n} bytes"


class _Repeated(dict):
    """A JSON object that gives a key twice (:func:`_pairs`); :func:`_check_tree` names it."""

    repeated: str = ""


class _Pairs:
    """``object_pairs_hook`` of one JSON parse: each object as a dict, marked (:class:`_Repeated`)
    when it gives a key twice, and ``repeated`` set."""

    def __init__(self) -> None:
        self.repeated = False

    def __call__(self, pairs: list[tuple[str, Any]]) -> dict:
        d = dict(pairs)
        if len(d) == len(pairs):
            return d
        self.repeated = True
        seen: set[str] = set()
        out = _Repeated(d)
        for key, _ in pairs:
            if key in seen:
                out.repeated = key
                break
            seen.add(key)
        return out


def _trail(trail: Any) -> str:
    """The spec path (``constraints[0].offset``) of a trail ``(parent trail, key or index)``."""
    keys: list[Any] = []
    while trail is not None:
        trail, key = trail
        keys.append(key)
    out = "spec"
    for key in reversed(keys):
        if isinstance(key, int):
            out += f"[{key}]"
        else:
            out = "constraints" if out == "spec" and key == "constraints" else f"{out}.{key}"
    return out


def _json_depth(data: bytes) -> tuple[int, int]:
    """(deepest nesting, byte offset where it is first reached) of the arrays and objects of JSON
    text, brackets inside strings left out: one pass of numpy over the bytes, before any parsing
    (a quote is escaped when an odd run of backslashes precedes it)."""
    import numpy as np

    a = np.frombuffer(data, np.uint8)
    quotes = np.flatnonzero(a == 34)
    slashes = np.flatnonzero(a == 92)
    if len(quotes) and len(slashes):
        first = np.ones(len(slashes), bool)
        first[1:] = slashes[1:] != slashes[:-1] + 1
        starts = slashes[first]  # runs of backslashes: where each starts and ends
        ends = slashes[np.r_[np.flatnonzero(first)[1:] - 1, len(slashes) - 1]]
        k = np.minimum(np.searchsorted(ends, quotes - 1), len(ends) - 1)
        escaped = (ends[k] == quotes - 1) & ((ends[k] - starts[k]) % 2 == 0)
        quotes = quotes[~escaped]
    step = np.zeros(256, np.int8)
    step[[91, 123]] = 1  # [ {
    step[[93, 125]] = -1  # ] }
    steps = step[a]
    at = np.flatnonzero(steps)
    if len(quotes):
        at = at[np.searchsorted(quotes, at) % 2 == 0]  # outside strings: an even number of quotes before
    if not len(at):
        return 0, 0
    depth = np.cumsum(steps[at], dtype=np.int64)
    deepest = int(np.argmax(depth))
    return int(depth[deepest]), int(at[deepest])


def _check_tree(doc: Any, path: str) -> None:
    """Refuse a spec nested deeper than :data:`MAX_SPEC_DEPTH` or with a key given twice in an
    object, naming where (one pass, without recursion: any depth is safe)."""
    stack: list[tuple[Any, int, Any]] = [(doc, 1, None)]
    while stack:
        node, depth, trail = stack.pop()
        if depth > MAX_SPEC_DEPTH:
            where = _trail(trail)
            shown = where if len(where) <= 120 else where[:60] + " ... " + where[-55:]
            raise FormatError(f"{path}: nested more than {MAX_SPEC_DEPTH} levels deep (at {shown})")
        if isinstance(node, _Repeated):
            raise FormatError(
                f"{path}: duplicate key {node.repeated!r} in {_trail(trail)} (each key once per object; "
                "a JSON parser would keep only the last value)"
            )
        if isinstance(node, dict):
            items = list(node.items())
        elif isinstance(node, list):
            items = list(enumerate(node))
        else:
            continue
        stack.extend((v, depth + 1, (trail, k)) for k, v in reversed(items) if isinstance(v, (dict, list)))


def _toml_error(path: str, text: str, exc: ValueError) -> FormatError:
    """The one line of a TOML syntax error; a key set twice is named from its line."""
    msg = " ".join(str(exc).split())
    m = re.search(r"\(at line (\d+), column \d+\)$", msg)
    if m and msg.startswith("Cannot overwrite a value"):
        lines = text.splitlines()
        n = int(m.group(1))
        line = lines[n - 1].strip() if 0 < n <= len(lines) else ""
        key = line.split("=", 1)[0].strip() if "=" in line else line
        if key:
            return FormatError(f"{path}: invalid TOML: duplicate key {key!r} at line {n} (it is already set)")
    return FormatError(f"{path}: invalid TOML: {msg}")


def _parse(path: str, ext: str, data: bytes) -> Any:
    """Parse a spec file's bytes: JSON for ``.json``, and for a ``.toml`` file whose text starts
    with ``{`` (never TOML); TOML otherwise. Errors name the parser that read it."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise FormatError(f"{path}: not a text file (UTF-8)") from None
    as_json = ext == ".json" or text.lstrip()[:1] == "{"
    deep = FormatError(f"{path}: nested more than {MAX_SPEC_DEPTH} levels deep")
    if as_json:
        depth, at = _json_depth(data)
        if depth > MAX_SPEC_DEPTH:
            line = data.count(b"\n", 0, at) + 1
            raise FormatError(f"{path}: nested more than {MAX_SPEC_DEPTH} levels deep (line {line})")
        pairs = _Pairs()
        try:
            doc = json.loads(text, object_pairs_hook=pairs)
        except json.JSONDecodeError as exc:
            raise FormatError(f"{path}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
        except RecursionError:
            raise deep from None
        except ValueError as exc:  # an integer of more digits than Python converts
            msg = " ".join(str(exc).split()).split("; use sys.")[0]
            raise FormatError(f"{path}: invalid JSON: {msg}") from None
        if pairs.repeated:  # a key given twice: found again, with its place (the walk, only now)
            _check_tree(doc, path)
        return doc
    try:
        doc = tomllib.loads(text)
    except RecursionError:
        raise deep from None
    except ValueError as exc:  # tomllib.TOMLDecodeError, an integer of too many digits
        raise _toml_error(path, text, exc) from None
    _check_tree(doc, path)  # (TOML refuses keys given twice itself)
    return doc


def load_spec(source: Any, *, max_size: int | None = None) -> dict:
    """Read a spec from a dict, or a ``.json`` / ``.toml`` file path.

    Parameters
    ----------
    source : dict or str or os.PathLike
        The spec itself, or the path of a JSON or TOML file.
    max_size : int, optional
        The largest file read, bytes; default :func:`max_spec_size` (64 MiB, or
        ``METADEFORM_MAX_SPEC_SIZE``).

    Returns
    -------
    dict
        The spec, as read (not yet checked: see :func:`parse_constraints`).

    Raises
    ------
    FormatError
        A path that is missing, not a regular file (a FIFO, a device, a directory) or larger than
        the limit; text that is not valid JSON or TOML (the message says which), nested deeper
        than :data:`MAX_SPEC_DEPTH` levels, or giving a key twice in one object (named, with its
        spec path).
    """
    if isinstance(source, dict):
        return source
    if not isinstance(source, (str, os.PathLike)):
        raise SpecError(f"spec: expected a dict or the path of a .json or .toml file, got {type(source).__name__}")
    path = os.fspath(source)
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".json", ".toml"):
        raise FormatError(f"{path}: spec files must end in .json or .toml")
    limit = max_spec_size() if max_size is None else int(max_size)
    if not os.path.exists(path):
        raise FormatError(f"{path}: cannot read spec file (no such file)")
    try:
        with open_regular(path) as fh:  # a FIFO, a device, a directory: refused, never read
            size = os.fstat(fh.fileno()).st_size
            if size > limit:
                raise FormatError(
                    f"{path}: the spec file is {_size(size)}, over the limit of {_size(limit)} "
                    f"(set {SPEC_SIZE_ENV} to read larger specs)"
                )
            data = fh.read(limit + 1)
    except OSError as exc:
        raise FormatError(f"{path}: cannot read spec file ({exc.strerror or exc})") from None
    if len(data) > limit:  # it grew while read
        raise FormatError(f"{path}: the spec file is over the limit of {_size(limit)} (set {SPEC_SIZE_ENV})")
    spec = _parse(path, ext, data)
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
    spec_base(spec)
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


def spec_base(spec: dict) -> Any:
    """The spec's ``"base"`` as its 4x4 matrix, or None when it has none.

    The base is the global affine part of the warp, B(P) = A P + t in
    ``Deform(P) = B(P) + sum_i dD_i f(r(P, C_i), R_i)`` (the local terms evaluated at the original
    P), in the spec's coordinates (its ``"crs"``, when it has one). Written as a transform's
    ``pivot``, ``scale``, ``rotate`` and ``translate`` or as a ``matrix`` (see
    :mod:`metadeform.transform`); a keyed base is taken at the spec's first key time.

    Parameters
    ----------
    spec : dict

    Returns
    -------
    (4, 4) float64 ndarray or None
        ``[[A, t], [0, 0, 0, 1]]``, read-only.

    Raises
    ------
    SpecError
        ``base...: ...``, naming the spec path: an unknown key, a matrix whose last row is not
        ``[0, 0, 0, 1]`` or whose linear part is not invertible.
    """
    value = spec.get("base") if isinstance(spec, dict) else None
    if value is None:
        return None
    if not isinstance(value, dict):
        raise SpecError(
            'base: expected an object: {"translate": [x, y, z]}, {"rotate": {"axis": [...], "degrees": a}}, '
            f'{{"scale": s}} or {{"matrix": 4x4}}, got {type(value).__name__}'
        )
    if keyed_values({"base": value}):  # an animated base: the spec at its first key time
        value = spec_at(spec, key_times(spec)[0])["base"]
    from .transform import parse_base

    return parse_base(value, "base")


def write_spec(spec: dict, path: str | os.PathLike) -> str:
    """Write a spec as JSON (indented) or TOML by the extension of ``path``, atomically (see
    :func:`metadeform.specfile.write_spec`).

    Returns
    -------
    str
        ``path``.
    """
    from .specfile import write_spec as write

    return write(spec, path)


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
