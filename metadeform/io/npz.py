"""NumPy ``.npz`` archives: the lossless interchange container of metadeform.

An archive holds the arrays

* ``points``: ``(N, 3)`` float32 or float64 (required),
* ``normals``: ``(N, 3)`` (optional),
* ``faces``: ``(F, 3)`` integer vertex indices (optional),
* ``attributes/<name>``: every per-point attribute, ``(N,)`` or ``(N, k)``, in its own dtype
  (:data:`ATTRIBUTE_PREFIX`),
* ``metadata/<key>``: every item of :attr:`Geometry.metadata` (``metadata/las/header``, ...), its
  bytes as a ``(n,)`` uint8 array (:data:`METADATA_PREFIX`),

read with :func:`numpy.load` (``allow_pickle=False``). Any numpy dtype but Python objects is kept,
byte order included, so a conversion to npz carries everything per-point, and every metadata item,
so that X -> npz -> X gives back what X's fresh writer reads from them (its header); what has
neither form (another format's ``extras``) cannot be stored.

Every other member of an archive (a user's own arrays, any other file) is listed in
:attr:`Geometry.extras` by its name and kept by a same-format write, with its exact bytes, as are
the arrays that did not change; changed points (and normals) are stored in the archive's dtype. The
archive stays compressed (``numpy.savez_compressed``) or not (``numpy.savez``) as it was, by its
members' ``compress_type``. Members are written the way :func:`numpy.savez` writes them
(:func:`numpy.lib.format.write_array` into a :class:`zipfile.ZipFile`) but without its keyword
arguments, which cannot carry an array named ``file`` or ``allow_pickle``.
"""

from __future__ import annotations

import hashlib
import io
import time
import zipfile
from dataclasses import dataclass
from typing import IO, Any, NoReturn

import numpy as np

from ..errors import FormatError, InputError
from ..errors import one_line as _message
from ._format import bytes_format
from ._geometry import Geometry
from ._store import store

__all__ = ["FORMAT", "ATTRIBUTE_PREFIX", "METADATA_PREFIX", "read", "write_same", "write_fresh"]

#: Prefix of the archive members holding attributes: ``attributes/<name>``.
ATTRIBUTE_PREFIX = "attributes/"
#: Prefix of the archive members holding :attr:`Geometry.metadata`: ``metadata/<format>/<item>``.
METADATA_PREFIX = "metadata/"
_SUFFIX = ".npy"


@dataclass(frozen=True)
class _NpzState:
    data: bytes
    compressed: bool
    n: int
    dtypes: dict  # key -> dtype as stored (points, normals, faces)
    digests: dict  # key -> _digest of the array as read (points, normals, faces, attributes/..., metadata/...)


def _fail(path: str, msg: str) -> NoReturn:
    raise FormatError(f"{path}: {msg}")


def _key(member: str) -> str | None:
    """The array name of an archive member (None for a member that is not a ``.npy`` file)."""
    return member[: -len(_SUFFIX)] if member.endswith(_SUFFIX) else None


def _managed(key: str | None) -> bool:
    return key in ("points", "normals", "faces") or (
        key is not None and key.startswith((ATTRIBUTE_PREFIX, METADATA_PREFIX))
    )


def _native(arr: np.ndarray) -> np.ndarray:
    return arr.astype(arr.dtype.newbyteorder("="), copy=False)


def _check_member(path: str, zf: zipfile.ZipFile, info: zipfile.ZipInfo, key: str) -> None:
    """A member's ``.npy`` header against its size: the data after the header are exactly the
    declared shape's bytes (numpy reads what the header declares and ignores the rest: a dtype
    edited from ``<f8`` to ``<f4`` would read half of the values)."""
    try:
        with zf.open(info) as f:
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, _, dtype = np.lib.format.read_array_header_1_0(f)
            else:
                shape, _, dtype = np.lib.format.read_array_header_2_0(f)
            offset = f.tell()
    except Exception as exc:  # ValueError, SyntaxError from a broken header
        _fail(path, f"array {key!r}: not a valid .npy member ({_message(exc)})")
    if dtype.hasobject:
        return  # refused when loaded (allow_pickle=False)
    need = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    have = info.file_size - offset
    if have != need:
        what = "truncated" if have < need else "wrong length"
        _fail(
            path,
            f"array {key!r}: {what}: its header declares shape {tuple(shape)} of {dtype} ({need} bytes), the "
            f"member holds {have} bytes of data",
        )


def read(path: str, data: bytes) -> Geometry:
    """Parse the bytes of a ``.npz`` archive (see :func:`metadeform.io.read`)."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            infos = zf.infolist()
            broken = zf.testzip()
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, OSError, ValueError) as exc:
        _fail(path, f"truncated or not a .npz archive ({_message(exc)})")
    except Exception as exc:  # zlib.error, NotImplementedError (unsupported compression), ...
        _fail(path, f"corrupt .npz archive ({_message(exc)})")
    if broken is not None:
        _fail(path, f"corrupt .npz archive: member {broken!r} fails its CRC check")
    keys = [_key(i.filename) for i in infos]
    names = [k if k is not None else i.filename for k, i in zip(keys, infos)]
    if "points" not in keys:
        _fail(path, f"no 'points' array (the archive holds: {', '.join(names) or 'nothing'})")
    arrays: dict[str, np.ndarray] = {}
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        for key, info in zip(keys, infos):
            if key is not None and _managed(key):
                _check_member(path, zf, info, key)
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        for key in keys:
            if key is None or not _managed(key):
                continue
            try:
                arrays[key] = npz[key]
            except ValueError as exc:
                if "allow_pickle" in str(exc):
                    _fail(path, f"array {key!r} holds Python objects, which are not loaded (allow_pickle=False)")
                _fail(path, f"array {key!r}: {_message(exc)}")
            except Exception as exc:
                _fail(path, f"array {key!r}: {_message(exc)}")
    points = arrays["points"]
    if points.ndim != 2 or points.shape[1] != 3:
        _fail(path, f"'points' has shape {tuple(points.shape)}, expected (N, 3)")
    if points.dtype.kind not in "iuf":
        _fail(path, f"'points' has dtype {points.dtype}, expected float32 or float64")
    n = len(points)
    normals = arrays.get("normals")
    if normals is not None and (normals.shape != (n, 3) or normals.dtype.kind not in "iuf"):
        _fail(path, f"'normals' has shape {tuple(normals.shape)} dtype {normals.dtype}, expected ({n}, 3) floats")
    faces = arrays.get("faces")
    if faces is not None:
        if faces.ndim != 2 or faces.shape[1] != 3 or faces.dtype.kind not in "iu":
            _fail(path, f"'faces' has shape {tuple(faces.shape)} dtype {faces.dtype}, expected (F, 3) integers")
        bad = (faces < 0) | (faces >= n)
        if bad.any():
            i = int(np.flatnonzero(bad.any(axis=1))[0])
            _fail(path, f"face {i} refers to vertex {int(faces[i][bad[i]][0])}, but there are {n} points")
    attributes = {}
    for key, arr in arrays.items():
        if not key.startswith(ATTRIBUTE_PREFIX):
            continue
        if arr.ndim not in (1, 2) or arr.shape[0] != n:
            _fail(path, f"{key!r} has shape {tuple(arr.shape)}, expected ({n},) or ({n}, k) (one row per point)")
        attributes[key[len(ATTRIBUTE_PREFIX) :]] = arr
    metadata = {}
    for key, arr in arrays.items():
        if not key.startswith(METADATA_PREFIX):
            continue
        item = key[len(METADATA_PREFIX) :]
        if arr.ndim != 1 or arr.dtype != np.uint8 or "/" not in item.strip("/"):
            _fail(
                path,
                f"{key!r} has shape {tuple(arr.shape)} dtype {arr.dtype}, expected 'metadata/<format>/<item>' "
                "holding (n,) uint8 bytes",
            )
        metadata[item] = arr.tobytes()
    extras = [name for key, name in zip(keys, names) if not _managed(key)]
    compressed = any(i.compress_type != zipfile.ZIP_STORED for i in infos)
    state = _NpzState(
        data=data,
        compressed=compressed,
        n=n,
        dtypes={k: arrays[k].dtype for k in ("points", "normals", "faces") if k in arrays},
        digests={k: _digest(v) for k, v in arrays.items()},
    )
    return Geometry(
        _native(points),
        None if normals is None else _native(normals),
        None if faces is None else faces.astype(np.int64),
        attributes=attributes,
        extras=extras,
        metadata=metadata,
        format="npz",
        source=path,
        _state=state,
    )


def _new_info(name: str, compressed: bool) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo(name, date_time=time.localtime(time.time())[:6])
    info.compress_type = zipfile.ZIP_DEFLATED if compressed else zipfile.ZIP_STORED
    return info


def _write_array(zf: zipfile.ZipFile, key: str, arr: np.ndarray, compressed: bool) -> None:
    with zf.open(_new_info(key + _SUFFIX, compressed), "w", force_zip64=True) as fp:
        np.lib.format.write_array(fp, np.asanyarray(arr), allow_pickle=False)


def _digest(arr: np.ndarray) -> tuple:
    """dtype, shape and a hash of the bytes: what tells an array that did not change (the geometry
    shares its arrays with the caller, who may change them in place)."""
    a = np.ascontiguousarray(arr)
    return a.dtype.str, a.dtype.descr, a.shape, hashlib.blake2b(a.view(np.uint8).data).digest()


def _arrays(geometry: Geometry, dtypes: dict) -> dict[str, np.ndarray]:
    """The managed arrays to write: points (and normals) in the archive's dtype, faces, attributes,
    metadata."""
    out: dict[str, Any] = {"points": store(geometry.points, dtypes.get("points", geometry.points.dtype))}
    if geometry.normals is not None:
        out["normals"] = store(geometry.normals, dtypes.get("normals", geometry.normals.dtype), name="normals")
    if geometry.faces is not None:
        faces = geometry.faces
        if dtypes.get("faces", faces.dtype) != faces.dtype:
            faces = store(faces, dtypes["faces"], name="faces")
        out["faces"] = faces
    for name, values in geometry.attributes.items():
        if values.dtype.hasobject:  # pragma: no cover - refused by _lost before writing
            raise InputError(f"attributes[{name!r}]: Python objects cannot be stored in a .npz archive")
        out[ATTRIBUTE_PREFIX + name] = values
    for key, value in geometry.metadata.items():
        out[METADATA_PREFIX + key] = np.frombuffer(value, np.uint8)
    return out


def write_same(geometry: Geometry, f: IO[bytes]) -> None:
    """Write a geometry read from a ``.npz`` archive to the open binary file ``f``: every member
    that did not change with its exact bytes, the changed ones in the archive's dtypes and
    compression (see the module docstring)."""
    state = geometry._state
    assert isinstance(state, _NpzState)  # io.write calls this for a geometry read from a .npz
    if len(geometry) != state.n:
        raise InputError(
            f"geometry.points: expected {state.n} rows (the points of {geometry.source}), got {len(geometry)}"
        )
    new = _arrays(geometry, state.dtypes)
    with zipfile.ZipFile(f, "w", allowZip64=True) as zout:
        with zipfile.ZipFile(io.BytesIO(state.data)) as zin:
            for info in zin.infolist():
                key = _key(info.filename)
                if _managed(key):
                    assert key is not None
                    if key not in new:
                        continue  # dropped from the geometry
                    arr = new.pop(key)
                    if _digest(arr) != state.digests.get(key):
                        _write_array(zout, key, arr, info.compress_type != zipfile.ZIP_STORED)
                        continue
                copy = zipfile.ZipInfo(info.filename, date_time=info.date_time)
                copy.compress_type, copy.external_attr = info.compress_type, info.external_attr
                copy.comment, copy.extra = info.comment, b""
                zout.writestr(copy, zin.read(info))
        for key, arr in new.items():
            _write_array(zout, key, arr, state.compressed)


def write_fresh(geometry: Geometry, f: IO[bytes]) -> None:
    """Write ``geometry`` as a new, uncompressed archive to the open binary file ``f`` (the
    layout of :func:`numpy.savez`)."""
    with zipfile.ZipFile(f, "w", allowZip64=True) as zout:
        for key, arr in _arrays(geometry, {}).items():
            _write_array(zout, key, arr, False)


def _lost(geometry: Geometry) -> list[str]:
    return [k for k, v in geometry.attributes.items() if v.dtype.hasobject]


FORMAT = bytes_format(
    "npz",
    (".npz",),
    read,
    None,
    _lost,
    None,
    "points, normals, faces, every attribute with its dtype and every metadata item; other arrays kept",
    dump_same=write_same,
    dump_fresh=write_fresh,
)
