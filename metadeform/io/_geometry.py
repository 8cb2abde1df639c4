"""The :class:`Geometry` container returned by :func:`metadeform.io.read`."""

from __future__ import annotations

from typing import Any

import numpy as np

from .._arrays import as_points
from ..errors import InputError

__all__ = ["Geometry"]


class Geometry:
    """Vertex positions (and normals, faces) of a file, plus what is needed to write it back.

    Parameters
    ----------
    points : (N, 3) float64 or float32 ndarray
        Vertex positions in world units.
    normals : (N, 3) float ndarray or None
        Per-vertex normals.
    faces : (F, 3) int64 ndarray or None
        Triangles as 0-based vertex indices.
    attributes : dict of str to ndarray, optional
        Every other per-point attribute: name -> ``(N,)`` or ``(N, k)`` array in the file's type
        (intensity, classification, colors, confidence, GPS time, ...).
    extras : sequence of str, optional
        What else the file holds that has no per-point form and no :attr:`metadata` item (OBJ
        texture coordinates, ...), by name: kept by a same-format write, listed as lost by a
        conversion.
    metadata : dict of str to bytes, optional
        File-level content that conversions carry (see :attr:`metadata`); None: none.

    Attributes
    ----------
    points : (N, 3) float32 or float64 ndarray
        Vertex positions in world units, in the dtype the file stores them (text formats:
        float64). The array is the caller's to change; :func:`metadeform.io.write` writes
        whatever it holds.
    normals : (N, 3) float ndarray or None
        Per-vertex normals: PLY ``nx ny nz`` (or ``normal_x ...``), OBJ ``vn`` when they map
        one-to-one onto the vertices, Expe ``.pts`` normals; None otherwise.
    faces : (F, 3) int64 ndarray or None
        Triangles (0-based), for convenience and rendering only: when the file is written back
        in its own format, the file's faces (and every other element) are copied verbatim and this
        attribute is not used. None when the file has no faces or not only triangles.
    attributes : dict of str to ndarray
        Per-point attributes other than positions and normals, each with N rows, in the file's
        types. Conversions to another format carry them where the target can hold them.
    extras : tuple of str
        Names of the file's content that has no per-point form (see Parameters).
    metadata : dict of str to bytes
        File-level content that a conversion carries to a format that holds it, keyed
        ``"<format>/<item>"`` (``"las/header"``, ``"las/vlrs"``, ``"ply/comments"``,
        ``"ply/element/<name>"``, ``"pcd/header"``, ...): UTF-8 JSON for structured items, the
        file's raw bytes for binary ones. A fresh writer of format X uses the ``X/...`` items; npz
        stores every item, so that X -> npz -> X gives back X's header. A format that holds
        neither lists the keys as lost.
    loose_normals : ((M, 3) float64 ndarray, (M, 3) ndarray) or None
        Normals that are not one per point (OBJ ``vn`` shared by the face corners that use them):
        their sites (the mean position of the vertices whose corners use each one, world units)
        and their values. :func:`metadeform.process.deform_file` carries them by the Jacobian at
        their sites; a same-format write stores them.
    format : str or None
        Format of the file read: ``"npy"``, ``"xyz"``, ``"expe"`` (Expe binary ``.pts``),
        ``"ply"`` or ``"obj"``; None for a geometry made by hand.
    source : str or None
        Path the geometry was read from.

    Notes
    -----
    Writing a geometry back to a file of its own format (same family of extensions) keeps every
    attribute of the original file: other vertex properties, other elements, comments, header,
    line layout; unchanged values keep their exact original bytes. Writing it to another format,
    or writing a hand-made geometry, writes only points, normals and faces.
    """

    __slots__ = (
        "points",
        "normals",
        "faces",
        "attributes",
        "extras",
        "metadata",
        "loose_normals",
        "format",
        "source",
        "_state",
    )

    def __init__(
        self,
        points: Any,
        normals: Any = None,
        faces: Any = None,
        *,
        attributes: Any = None,
        extras: Any = (),
        metadata: Any = None,
        loose_normals: Any = None,
        format: str | None = None,
        source: str | None = None,
        _state: Any = None,
    ):
        self.points = as_points(points, "points")
        n = self.points.shape[0]
        if normals is not None:
            normals = as_points(normals, "normals")
            if normals.shape[0] != n:
                raise InputError(f"normals: expected {n} rows (one per point), got {normals.shape[0]}")
        self.normals = normals
        if faces is not None:
            faces = np.asarray(faces)
            if faces.ndim != 2 or faces.shape[1] != 3 or faces.dtype.kind not in "iu":
                raise InputError(
                    f"faces: expected an (F, 3) integer array, got shape {tuple(faces.shape)} dtype {faces.dtype}"
                )
        self.faces = faces
        attrs: dict[str, np.ndarray] = {}
        for name, value in (attributes or {}).items():
            arr = np.asarray(value)
            if arr.ndim not in (1, 2) or arr.shape[0] != n:
                raise InputError(
                    f"attributes[{name!r}]: expected {n} rows (one per point), got shape {tuple(arr.shape)}"
                )
            attrs[str(name)] = arr
        self.attributes = attrs
        self.extras = tuple(str(e) for e in extras)
        meta: dict[str, bytes] = {}
        for key, value in (metadata or {}).items():
            if not isinstance(key, str) or "/" not in key.strip("/"):
                raise InputError(f"metadata: expected keys '<format>/<item>', got {key!r}")
            if not isinstance(value, (bytes, bytearray, memoryview)):
                raise InputError(f"metadata[{key!r}]: expected bytes, got {type(value).__name__}")
            meta[key] = bytes(value)
        self.metadata = meta
        if loose_normals is not None:
            sites, values = (as_points(a, f"loose_normals[{i}]") for i, a in enumerate(loose_normals))
            if sites.shape != values.shape:
                raise InputError(f"loose_normals: sites {sites.shape} and normals {values.shape} differ")
            loose_normals = (sites, values)
        self.loose_normals = loose_normals
        self.format = format
        self.source = source
        self._state = _state

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def __repr__(self) -> str:
        parts = [f"{len(self)} points ({self.points.dtype})"]
        if self.normals is not None:
            parts.append("normals")
        if self.faces is not None:
            parts.append(f"{len(self.faces)} faces")
        if self.attributes:
            parts.append("attributes " + ", ".join(self.attributes))
        if self.format:
            parts.append(f"format={self.format!r}")
        if self.source:
            parts.append(f"source={self.source!r}")
        return f"Geometry({', '.join(parts)})"

    def with_points(self, new_points: Any, new_normals: Any = None, new_loose_normals: Any = None) -> Geometry:
        """A copy with new vertex positions (and normals), to write back with every attribute.

        Parameters
        ----------
        new_points : (N, 3) array_like
            New vertex positions in world units, one per vertex (same N). They are written in the
            file's precision (a float32 PLY stays float32).
        new_normals : (N, 3) array_like or None
            New normals; None keeps the current ones. Only for geometries that have normals
            (or hand-made ones).
        new_loose_normals : (M, 3) array_like or None
            New values of :attr:`loose_normals` (same sites); None keeps the current ones.

        Returns
        -------
        Geometry
            Shares the file state (and faces) with ``self``; ``self`` is not changed.

        Raises
        ------
        InputError
            On a wrong shape or row count, or normals for a file without normals.
        """
        points = as_points(new_points, "new_points")
        n = len(self)
        if points.shape[0] != n:
            raise InputError(f"new_points: expected {n} rows (one per vertex), got {points.shape[0]}")
        if new_normals is None:
            normals = self.normals
        else:
            normals = as_points(new_normals, "new_normals")
            if normals.shape[0] != n:
                raise InputError(f"new_normals: expected {n} rows (one per vertex), got {normals.shape[0]}")
            if self.normals is None and self._state is not None:
                raise InputError(
                    f"new_normals: the {self.format} file {self.source!r} has no per-vertex normals to replace"
                )
        loose = self.loose_normals
        if new_loose_normals is not None:
            if loose is None:
                raise InputError("new_loose_normals: this geometry has no loose normals")
            loose = (loose[0], new_loose_normals)
        return Geometry(
            points,
            normals,
            self.faces,
            attributes=self.attributes,
            extras=self.extras,
            metadata=self.metadata,
            loose_normals=loose,
            format=self.format,
            source=self.source,
            _state=self._state,
        )

    def without(self, names: Any) -> Geometry:
        """A copy without the named parts (attribute names, ``"normals"``, ``"faces"``, extras,
        metadata keys), and without the file state: what a conversion writes after dropping what the
        target cannot hold."""
        drop = set(names)
        return Geometry(
            self.points,
            None if "normals" in drop else self.normals,
            None if "faces" in drop else self.faces,
            attributes={k: v for k, v in self.attributes.items() if k not in drop},
            extras=[e for e in self.extras if e not in drop],
            metadata={k: v for k, v in self.metadata.items() if k not in drop},
            source=self.source,
        )
