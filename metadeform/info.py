"""What a scan file holds, for ``metadeform info``: the first thing to look at before writing a spec.

:func:`describe` gives one file's summary as a dict of JSON values; :func:`text` lays it out for
people. Both read as little as the format allows: a LAS/LAZ file's header only (laspy; its bounds
are the header's), the header and node tree of a PLY, PCD or E57 file, and otherwise one streamed
pass over the points (:func:`metadeform.io.open`) for the bounds.

The summary's keys (every format):

=================  ============================================================================
``file``           the path as given
``format``         the format's name in :data:`metadeform.io.FORMATS` (``las``, ``ply``, ``e57``...)
``version``        the format's version where it has one (LAS ``"1.4"``, PLY ``"1.0"``, PCD
                   ``"0.7"``, E57 ``"1.0"``), else null
``bytes``          the file's size
``points``         the number of points (vertices)
``bounds``         ``{"min": [x, y, z], "max": [x, y, z], "source": "header" | "points"}`` of the
                   finite points, in the file's coordinates and units; null when there are none
``nonfinite``      points with a NaN or infinite coordinate (null where the bounds come from the
                   header)
``coordinates``    how x, y, z are stored (``float32``, ``float64``, ``int32 x scale + offset``...)
``crs``            the coordinate reference system the file records (``name``, ``epsg``, ``code``,
                   ``units`` of x, y, z, ``geographic``, ``source``, ``vertical``, ``warning``: the
                   one-line inconsistency of the CRS with the coordinates, or null), null when it
                   records none (only LAS/LAZ/COPC files record one: the others take ``--crs``), or
                   ``{"error": ...}`` for a record pyproj does not understand
``normals``        whether the file has per-point normals (carried by the Jacobian)
``attributes``     every other per-point attribute, name -> type (``uint16``; ``float32[3]`` for
                   an (N, 3) one), as the reader names them (the names a spec's ``mask`` uses)
``faces``          the number of faces (meshes), else null
=================  ============================================================================

and one more key named after the format with what is particular to it: ``las`` (point format,
compression, COPC, scales, offsets, GUID, system and software, creation date, global encoding,
VLRs and EVLRs), ``ply`` (encoding, comments, ``obj_info`` lines, elements with their
properties), ``pcd`` (the header fields), ``e57`` (scans with their names, GUIDs, poses, fields;
images), ``xyz`` (columns and their separator), ``npz`` (the archive's metadata items and other
members).
"""

from __future__ import annotations

import builtins
import os
import textwrap
import zipfile
from typing import Any

import numpy as np

from .errors import FormatError, MetadeformError, require

__all__ = ["describe", "describe_all", "text"]

#: The formats read by laspy (their header is the LAS header).
_LAS = ("las", "copc")


def _type(dtype: np.dtype, shape: tuple[int, ...] = ()) -> str:
    """``uint16``, ``float32[3]``."""
    dt = np.dtype(dtype)
    if dt.subdtype is not None:
        dt, sub = dt.subdtype
        shape = tuple(sub) + tuple(shape)
    name = dt.name if dt.kind != "V" else str(dt)
    return name + "".join(f"[{k}]" for k in shape)


def _attributes(reader: Any, first: Any) -> dict[str, str]:
    """Name -> type of the reader's attributes; the shapes of (N, k) ones from the first chunk."""
    values = dict(first.attributes) if first is not None else {}
    out = {}
    for name, dt in reader.attributes.items():
        v = values.get(name)
        out[name] = _type(dt, tuple(v.shape[1:]) if v is not None else ())
    return out


def _bounds(lo: np.ndarray, hi: np.ndarray, source: str) -> dict[str, Any] | None:
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        return None
    return {"min": [float(v) for v in lo], "max": [float(v) for v in hi], "source": source}


def _scan_points(reader: Any) -> tuple[dict[str, Any] | None, int, Any, str | None]:
    """(bounds, nonfinite count, first chunk, coordinate type) by one pass over the chunks."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    nonfinite = 0
    first = None
    kind = None
    for chunk in reader.chunks():
        pts = chunk.points
        if first is None:
            first, kind = chunk, pts.dtype.name
        ok = np.isfinite(pts).all(axis=1)
        nonfinite += int(len(ok) - np.count_nonzero(ok))
        if ok.any():
            good = pts[ok] if not ok.all() else pts
            lo = np.minimum(lo, good.min(axis=0))
            hi = np.maximum(hi, good.max(axis=0))
    return _bounds(lo, hi, "points"), nonfinite, first, kind


def _crs(path: str, bounds: dict[str, Any] | None) -> dict[str, Any] | None:
    from . import crs as crs_module

    try:
        fc = crs_module.read_crs(path)
    except FormatError as exc:
        msg = str(exc)
        return {"error": msg[len(path) + 2 :] if msg.startswith(path + ": ") else msg}
    if fc is None:
        return None
    out = fc.to_dict()
    out["warning"] = fc.warning([bounds["min"], bounds["max"]]) if bounds is not None else None
    return out


# -- per format -------------------------------------------------------------------------------


def _las(path: str, out: dict[str, Any]) -> None:
    laspy = require("laspy", "metadeform info on LAS files", "pip install 'metadeform[scans]'")
    try:
        with laspy.open(path) as reader:
            h = reader.header
            evlrs = list(h.evlrs) if h.evlrs is not None else []
    except Exception as exc:
        raise FormatError(f"{path}: cannot read the LAS header: {' '.join(str(exc).split())}") from None

    def records(vlrs: list) -> list[dict[str, Any]]:
        rows = []
        for v in vlrs:
            try:
                size = len(v.record_data_bytes())
            except Exception:  # a VLR laspy parses but cannot serialise again
                size = None
            rows.append(
                {"user_id": v.user_id, "record_id": int(v.record_id), "description": v.description, "bytes": size}
            )
        return rows

    vlrs = records(list(h.vlrs))
    copc = any(v["user_id"] == "copc" and v["record_id"] == 1 for v in vlrs)
    out["version"] = f"{h.version.major}.{h.version.minor}"
    out["bounds"] = _bounds(np.asarray(h.mins, float), np.asarray(h.maxs, float), "header")
    out["nonfinite"] = None
    out["coordinates"] = "int32 x scale + offset"
    date = h.creation_date
    out["las"] = {
        "point_format": int(h.point_format.id),
        "compressed": bool(h.are_points_compressed),
        "copc": copc,
        "scales": [float(v) for v in h.scales],
        "offsets": [float(v) for v in h.offsets],
        "guid": str(h.uuid),
        "system_identifier": h.system_identifier,
        "generating_software": h.generating_software,
        "creation_date": date.isoformat() if date is not None else None,
        "global_encoding": int(h.global_encoding.value),
        "file_source_id": int(h.file_source_id),
        "extra_bytes": [d.name for d in h.point_format.extra_dimensions],
        "vlrs": vlrs,
        "evlrs": records(evlrs),
    }
    if copc:  # the octree, as laspy's COPC reader sees it
        try:
            with laspy.CopcReader.open(path) as r:
                ci = r.copc_info
                nodes = r.root_page.entries
                out["las"]["copc_info"] = {
                    "center": [float(v) for v in ci.center],
                    "halfsize": float(ci.halfsize),
                    "spacing": float(ci.spacing),
                    "root_page_nodes": len(nodes),
                    "root_page_points": int(sum(e.point_count for e in nodes.values())),
                    "depth": int(max((k.level for k in nodes), default=0)),
                }
        except Exception as exc:
            out["las"]["copc_info"] = {"error": f"laspy's COPC reader cannot read it: {' '.join(str(exc).split())}"}


def _ply(path: str, out: dict[str, Any]) -> None:
    from .io._ply_header import read_header

    header, head = read_header(path)
    lines = head[: header.length].decode("latin-1").splitlines()

    def text_of(keyword: str) -> list[str]:  # the header's comment / obj_info lines, without the keyword
        return [ln.strip()[len(keyword) :].strip() for ln in lines if ln.split()[:1] == [keyword]]

    comments, obj_info = text_of("comment"), text_of("obj_info")
    elements = []
    for el in header.elements:
        props = {}
        for p in el.props:
            t = np.dtype(p.type).name
            props[p.name] = f"list of {t} ({np.dtype(p.count_type).name} count)" if p.is_list else t
        elements.append({"name": el.name, "count": int(el.count), "properties": props})
    vertex = next((el for el in header.elements if el.name == "vertex"), None)
    if vertex is not None:
        xt = {p.name: np.dtype(p.type).name for p in vertex.props if not p.is_list}
        out["coordinates"] = ", ".join(dict.fromkeys(xt[c] for c in ("x", "y", "z") if c in xt)) or None
    faces = next((el for el in header.elements if el.name == "face"), None)
    out["faces"] = int(faces.count) if faces is not None else None
    out["version"] = header.version
    out["ply"] = {"encoding": header.format, "comments": comments, "obj_info": obj_info, "elements": elements}


def _pcd(path: str, out: dict[str, Any]) -> None:
    from .io import pcd

    with builtins.open(path, "rb") as f:
        prefix = f.read(pcd._MAX_HEADER)
    header = pcd._parse_header(path, prefix)
    lines = prefix[: header.length].decode("latin-1").splitlines()
    version = next((ln.split()[1] for ln in lines if ln.split()[:1] == ["VERSION"] and len(ln.split()) > 1), None)
    fields = list(header.fields)
    out["version"] = version
    out["pcd"] = {
        "fields": [f.name for f in fields],
        "size": [f.size for f in fields],
        "type": [f.type for f in fields],
        "count": [f.count for f in fields],
        "width": int(header.width),
        "height": int(header.height),
        "viewpoint": [float(v) for v in header.viewpoint],
        "data": header.encoding,
    }


def _e57(path: str, out: dict[str, Any]) -> None:
    from .io import e57

    d = e57.describe(path)
    out.update(
        version=d["version"],
        points=d["points"],
        normals=d["normals"],
        coordinates=d["coordinates"],
        attributes={k: _type(v) for k, v in d["attributes"].items()},
        e57=d["e57"],
    )
    b = d["bounds"]
    out["bounds"] = None if b is None else {"min": b[0], "max": b[1], "source": "points"}
    out["nonfinite"] = None


def _xyz(reader: Any, out: dict[str, Any]) -> None:
    columns = getattr(reader, "columns", None)
    if columns is not None or getattr(reader, "delimiter", None) is not None:
        out["xyz"] = {"columns": list(columns) if columns else None, "delimiter": getattr(reader, "delimiter", None)}


def _npz(path: str, out: dict[str, Any]) -> None:
    from .io.npz import ATTRIBUTE_PREFIX, METADATA_PREFIX

    try:
        with zipfile.ZipFile(path) as z:
            names = [n.removesuffix(".npy") for n in z.namelist()]
    except (zipfile.BadZipFile, OSError) as exc:  # pragma: no cover - io.open refused it first
        raise FormatError(f"{path}: not a zip archive ({exc})") from None
    known = ("points", "normals", "faces")
    out["npz"] = {
        "metadata": [n[len(METADATA_PREFIX) :] for n in names if n.startswith(METADATA_PREFIX)],
        "other_members": [
            n
            for n in names
            if n not in known and not n.startswith(ATTRIBUTE_PREFIX) and not n.startswith(METADATA_PREFIX)
        ],
    }


def describe(path: str | os.PathLike) -> dict[str, Any]:
    """A summary of what a point cloud, mesh or scan file holds (see the module docstring).

    Parameters
    ----------
    path : str or os.PathLike
        Any file :func:`metadeform.io.read` reads.

    Returns
    -------
    dict
        JSON values only (``json.dumps`` takes it as it is).

    Raises
    ------
    FormatError
        A missing, unreadable, unsupported, corrupt or truncated file (one line naming it).
    MissingDependencyError
        The library of the format is not installed.
    """
    from . import io

    p = os.fspath(path)
    fmt = io.format_of(p)
    try:
        size = os.path.getsize(p)
    except OSError:
        size = None
    out: dict[str, Any] = {
        "file": p,
        "format": fmt.name,
        "version": None,
        "bytes": size,
        "points": 0,
        "bounds": None,
        "nonfinite": None,
        "coordinates": None,
        "crs": None,
        "normals": False,
        "attributes": {},
        "faces": None,
    }
    if fmt.name == "e57":
        if size is None:
            io.open(p)  # the one-line message of a missing or unreadable file
        _e57(p, out)
        return out
    with io.open(p) as reader:
        out["points"] = int(reader.n_points)
        out["normals"] = bool(reader.has_normals)
        if fmt.name in _LAS:
            _las(p, out)
            first = next(iter(reader.chunks(1)), None) if reader.n_points else None
        else:
            out["bounds"], out["nonfinite"], first, out["coordinates"] = _scan_points(reader)
        out["attributes"] = _attributes(reader, first)
        geometry = getattr(reader, "geometry", None)  # formats read whole: faces
        if geometry is not None and geometry.faces is not None:
            out["faces"] = int(len(geometry.faces))
        if fmt.name == "xyz":
            _xyz(reader, out)
    if fmt.name in _LAS:
        out["crs"] = _crs(p, out["bounds"])
    elif fmt.name == "ply":
        _ply(p, out)
    elif fmt.name == "pcd":
        _pcd(p, out)
    elif fmt.name == "npz":
        _npz(p, out)
    return out


# -- text -------------------------------------------------------------------------------------

_WIDTH = 100
_NAMES = {
    "las": "LAS",
    "copc": "LAS",
    "ply": "PLY",
    "pcd": "PCD",
    "e57": "E57",
    "npz": "npz",
    "npy": "npy",
    "xyz": "text",
}
_KEY = 13  # width of the key column


def _num(v: float, single: bool = False) -> str:
    """The shortest text of a float64 (or, ``single``, a float32) value."""
    return str(np.float32(v)) if single else repr(float(v))


#: LAS global encoding bits (LAS 1.4 R15, table 4).
_ENCODING_BITS = {
    1: "adjusted standard GPS time",
    2: "waveform data internal",
    4: "waveform data external",
    8: "synthetic return numbers",
    16: "CRS as WKT",
}


def _lines(key: str, items: list[str], sep: str = ", ") -> list[str]:
    """``key`` and ``items`` joined, wrapped under the value column."""
    pad = " " * (_KEY + 2)
    room = _WIDTH - len(pad)
    if len(items) <= 1:  # one text: wrapped at spaces
        wrapped = textwrap.wrap(items[0] if items else "none", room, break_on_hyphens=False) or [""]
    else:  # a list: items kept whole on a line where they fit
        wrapped = [""]
        for k, item in enumerate(items):
            piece = item + (sep.rstrip() if k < len(items) - 1 else "")
            if wrapped[-1] and len(wrapped[-1]) + 1 + len(piece) > room:
                wrapped.append("")
            wrapped[-1] += (" " if wrapped[-1] else "") + piece
    return [f"  {key:<{_KEY}}{wrapped[0]}"] + [pad + w for w in wrapped[1:]]


def _crs_text(c: dict[str, Any] | None, fmt: str) -> list[str]:
    if c is None:
        if fmt in _LAS:
            return _lines("crs", ["none recorded (deform and batch take --crs where you know it)"])
        return _lines(
            "crs", [f"none ({_NAMES.get(fmt, fmt)} files record none; deform and batch take --crs where you know it)"]
        )
    if "error" in c:
        return _lines("crs", [f"unreadable: {c['error']}"])
    code = f" ({c['code']})" if c.get("code") else ""
    units = c.get("units") or ["?", "?", "?"]
    unit_text = f"x {units[0]}, y {units[1]}, z {units[2]}"
    if units[0] == units[1] == units[2]:
        unit_text = f"{units[0]} (x, y, z)"
    out = _lines("crs", [f"{c['name']}{code}, from its {c['source']}; units {unit_text}"], "")
    if c.get("warning"):
        out += _lines("", [f"warning: {c['warning']}"], "")
    return out


def text(info: dict[str, Any]) -> str:
    """The summary of :func:`describe` as lines for people (no trailing newline)."""
    fmt = info["format"]
    what = _NAMES.get(fmt, fmt.upper())
    if info.get("version"):
        what += f" {info['version']}"
    las = info.get("las")
    if las:
        what += f", point format {las['point_format']}"
        if las["copc"]:
            what += ", COPC"
        elif las["compressed"]:
            what += ", LAZ"
    if info.get("ply"):
        what += f" ({info['ply']['encoding']})"
    if info.get("pcd"):
        what += f" (DATA {info['pcd']['data']})"
    size = f", {info['bytes']:,} bytes" if info.get("bytes") is not None else ""
    out = [f"{info['file']}: {what}{size}"]
    pts = f"{info['points']:,}"
    if info.get("faces") is not None:
        pts += f", {info['faces']:,} faces"
    if info.get("nonfinite"):
        pts += f" ({info['nonfinite']:,} with NaN or infinite coordinates)"
    out += _lines("points", [pts], "")
    b = info.get("bounds")
    if b is None:
        out += _lines("bounds", ["none (no finite point)" if info["points"] else "none (no points)"], "")
    else:
        src = " (the header's)" if b["source"] == "header" else ""
        single = info.get("coordinates") == "float32"
        for j, a in enumerate("xyz"):
            if las:  # in the digits of the axis's scale (the header's float64 values are not exact)
                digits = max(0, int(np.ceil(-np.log10(las["scales"][j]) - 1e-9))) if las["scales"][j] > 0 else 6
                lo, hi = (f"{b[k][j]:.{digits}f}" for k in ("min", "max"))
            else:
                lo, hi = _num(b["min"][j], single), _num(b["max"][j], single)
            out += _lines("bounds" if j == 0 else "", [f"{a} {lo} .. {hi}{src if j == 2 else ''}"], "")
    if info.get("coordinates"):
        coords = info["coordinates"]
        if las:
            scales, offsets = (" ".join(_num(v) for v in las[k]) for k in ("scales", "offsets"))
            coords += f": scale {scales}, offset {offsets}"
        out += _lines("coordinates", [coords], "")
    out += _crs_text(info.get("crs"), fmt)
    out += _lines("normals", ["yes (turned by the Jacobian)" if info.get("normals") else "no"], "")
    out += _lines("attributes", [f"{k} {t}" for k, t in info.get("attributes", {}).items()])
    if las:
        out += _lines("guid", [las["guid"]], "")
        out += _lines(
            "software",
            [f"{las['generating_software']!r}, system {las['system_identifier']!r}, created {las['creation_date']}"],
            "",
        )
        ge = las["global_encoding"]
        bits = ", ".join(v for k, v in _ENCODING_BITS.items() if ge & k)
        bits = f" ({bits})" if bits else ""
        out += _lines("encoding", [f"global encoding {ge}{bits}, file source id {las['file_source_id']}"], "")
        ci = las.get("copc_info")
        if ci is not None and "error" in ci:
            out += _lines("copc", [ci["error"]], "")
        elif ci is not None:
            c = " ".join(_num(v) for v in ci["center"])
            out += _lines(
                "copc",
                [
                    f"octree center {c}, halfsize {_num(ci['halfsize'])}, spacing {_num(ci['spacing'])}; "
                    f"root page: {ci['root_page_nodes']:,} nodes, {ci['root_page_points']:,} points, "
                    f"depth {ci['depth']}"
                ],
                "",
            )
        for key in ("vlrs", "evlrs"):
            rows = [
                f"{v['user_id']}/{v['record_id']}"
                + (f" {v['description']!r}" if v["description"] else "")
                + (f" ({v['bytes']:,} bytes)" if v["bytes"] is not None else "")
                for v in las[key]
            ]
            out += _lines(key, rows, "; ")
    ply = info.get("ply")
    if ply:
        for el in ply["elements"]:
            props = [f"{k} {t}" for k, t in el["properties"].items()]
            out += _lines("element", [f"{el['name']} x {el['count']:,}: " + ", ".join(props)], "")
        for key in ("comments", "obj_info"):
            for line in ply[key]:
                out += _lines(key.removesuffix("s"), [line], "")
    pcd = info.get("pcd")
    if pcd:
        fields = [
            f"{n} {t}{s}" + (f" x {c}" if c != 1 else "")
            for n, s, t, c in zip(pcd["fields"], pcd["size"], pcd["type"], pcd["count"])
        ]
        out += _lines("fields", fields)
        out += _lines("organized", [f"WIDTH {pcd['width']} x HEIGHT {pcd['height']}"], "")
        out += _lines("viewpoint", [" ".join(_num(v) for v in pcd["viewpoint"])], "")
    e57 = info.get("e57")
    if e57:
        if e57.get("coordinate_metadata"):
            out += _lines("coordinates", [f"coordinateMetadata {e57['coordinate_metadata']!r}"], "")
        for k, s in enumerate(e57["scans"]):
            pose = "no pose"
            if s["pose"]:
                r, t = s["pose"].get("rotation", {}), s["pose"].get("translation", {})
                pose = (
                    f"pose rotation (w x y z) {' '.join(_num(r.get(a, 0.0)) for a in 'wxyz')}, "
                    f"translation {' '.join(_num(t.get(a, 0.0)) for a in 'xyz')}"
                )
            out += _lines(
                f"scan {k}", [f"{s['name']!r} {s['guid']}, {s['points']:,} points ({s['coordinates']}), {pose}"], ""
            )
        for k, im in enumerate(e57["images"]):
            size = f", {im['width']} x {im['height']} pixels" if im.get("width") and im.get("height") else ""
            kind = f"{im.get('representation', '?')} {im.get('image') or ''}".strip()
            scan = f", of scan {im['scan_guid']}" if im.get("scan_guid") else ""
            out += _lines(
                f"image {k}", [f"{im['name']!r} {im['guid']}: {kind}, {im.get('bytes', 0):,} bytes{size}{scan}"], ""
            )
    xyz = info.get("xyz")
    if xyz:
        sep = {None: "whitespace", ",": "commas", ";": "semicolons"}.get(xyz["delimiter"], repr(xyz["delimiter"]))
        out += _lines("columns", [" ".join(xyz["columns"] or ["x", "y", "z"]) + f" (separated by {sep})"], "")
    npz = info.get("npz")
    if npz:
        out += _lines("metadata", npz["metadata"])
        if npz["other_members"]:
            out += _lines("members", npz["other_members"])
    return "\n".join(out)


def describe_all(paths: list[str]) -> list[dict[str, Any] | MetadeformError]:
    """:func:`describe` of every path; a file that cannot be described gives its error instead."""
    out: list[dict[str, Any] | MetadeformError] = []
    for p in paths:
        try:
            out.append(describe(p))
        except MetadeformError as exc:
            out.append(exc)
    return out
