"""Spec files written by the commands that make specs (``fit``, ``solve``): JSON or TOML, by the
output's extension.

A ``.json`` output is indented JSON; a ``.toml`` output is TOML written by tomli-w (the writer
that goes with the standard library's reader, ``tomllib``; ``pip install 'metadeform[toml]'``):
the constraints as an array of tables (``[[constraints]]``), numbers as Python's shortest
round-trip repr, so :func:`metadeform.spec.load_spec` reads back the same spec. TOML has no null:
a key whose value is None is left out (None means "the default" in a spec), and None inside an
array is refused. Every file is written atomically.
"""

from __future__ import annotations

import json
import math
import os
from typing import Any

from .errors import InputError, require

__all__ = ["write_spec", "to_toml", "EXTENSIONS"]

#: The extensions a spec is written as.
EXTENSIONS = (".json", ".toml")


def _plain(value: Any, where: str) -> Any:
    """The spec as TOML can hold it: None keys dropped, numpy scalars as Python numbers."""
    if isinstance(value, dict):
        return {str(k): _plain(v, f"{where}.{k}" if where else str(k)) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple)):
        out = []
        for i, v in enumerate(value):
            if v is None:
                raise InputError(f"{where}[{i}]: null, which TOML cannot hold; write the spec as .json")
            out.append(_plain(v, f"{where}[{i}]"))
        return out
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):  # numpy scalars and arrays
        return _plain(value.tolist(), where)
    if isinstance(value, float) and not math.isfinite(value):
        raise InputError(f"{where}: {value!r} is not a finite number")
    return value


def to_toml(spec: dict) -> str:
    """The TOML text of a spec.

    Parameters
    ----------
    spec : dict

    Returns
    -------
    str

    Raises
    ------
    MissingDependencyError
        If tomli-w is not installed.
    InputError
        A null inside an array, a non-finite number.
    """
    tomli_w = require("tomli_w", "writing .toml specs", "pip install 'metadeform[toml]'")
    return str(tomli_w.dumps(_plain(spec, "")))


def write_spec(spec: dict, path: str | os.PathLike) -> str:
    """Write a spec as JSON (indented) or TOML by the extension of ``path``, atomically.

    Parameters
    ----------
    spec : dict
    path : str or os.PathLike
        ``.json`` or ``.toml``.

    Returns
    -------
    str
        ``path``.

    Raises
    ------
    InputError
        Another extension; for TOML, what TOML cannot hold.
    MissingDependencyError
        A ``.toml`` output without tomli-w.
    """
    from .io._atomic import atomic_output

    p = os.fspath(path)
    ext = os.path.splitext(p)[1].lower()
    if ext not in EXTENSIONS:
        raise InputError(f"{p}: specs are written as .json or .toml, not {ext or 'no extension'}")
    text = to_toml(spec) if ext == ".toml" else json.dumps(spec, indent=2, allow_nan=False) + "\n"
    with atomic_output(p, "w") as fh:
        fh.write(text)
    return p
