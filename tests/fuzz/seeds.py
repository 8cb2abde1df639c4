"""Valid seed files for the fuzz harness, one or two per format, written independently of
metadeform: by laspy (LAS, LAZ), copclib (COPC), pye57 (E57) or byte by byte (the others).

Each :class:`Seed` carries its bytes, a spec that moves some of its points (a point constraint at
the middle of the cloud, a radius of a third of its extent) and ``marks``: offsets of its structure
that only the writing library knows (LAZ chunks, COPC nodes), for the cuts of :mod:`fuzz.mutants`.
"""

from __future__ import annotations

import os
import struct
import tempfile
import zipfile
from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: The formats fuzzed: name -> file extension.
FORMATS = {
    "las": ".las",
    "laz": ".laz",
    "copc": ".copc.laz",
    "pcd-ascii": ".pcd",
    "pcd-binary": ".pcd",
    "e57": ".e57",
    "ply-ascii": ".ply",
    "ply-binary": ".ply",
    "obj": ".obj",
    "off": ".off",
    "stl": ".stl",
    "npy": ".npy",
    "npz": ".npz",
    "xyz": ".xyz",
}

#: The reader kind of each format (the checker of :mod:`fuzz.strict` that judges it).
KIND = {f: f.split("-")[0] for f in FORMATS}


@dataclass
class Seed:
    """A valid file of format ``fmt``: its bytes, a spec moving some of its points, the offsets of
    its structure a library knew (``marks``: ``(offset, label)``)."""

    fmt: str
    name: str
    data: bytes
    spec: dict
    marks: list = field(default_factory=list)

    @property
    def ext(self) -> str:
        return FORMATS[self.fmt]


def spec_for(points: np.ndarray) -> dict:
    """A point constraint at the middle of ``points`` (n, 3) with a radius of a third of their
    extent, moving by a twentieth of it along z: some points move, most do not."""
    p = np.asarray(points, dtype=np.float64)
    lo, hi = p.min(axis=0), p.max(axis=0)
    extent = float((hi - lo).max()) or 1.0
    centre = np.median(p, axis=0)
    return {
        "description": "fuzz: moves the points near the middle of the seed",
        "constraints": [
            {
                "kind": "point",
                "center": [float(c) for c in centre],
                "radius": extent / 3,
                "offset": [0.0, 0.0, extent / 20],
            }
        ],
    }


# ------------------------------------------------------------------------------------ meshes


def _mesh(rng, n=60):
    """Vertices (n, 3), unit normals and 2n triangles over them (every vertex used)."""
    v = rng.standard_normal((n, 3)) * 10
    nrm = rng.standard_normal((n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    faces = np.concatenate([np.stack([np.arange(n), (np.arange(n) + 1) % n, (np.arange(n) + 7) % n], 1)])
    faces = np.concatenate([faces, rng.integers(0, n, (n, 3))])
    return v, nrm, faces


def _ply(rng, fmt: str) -> Seed:
    import io_files

    mesh = io_files.make_mesh(rng, n=60)
    data = io_files.ply_bytes(fmt, mesh)
    kind = "ply-ascii" if fmt == "ascii" else "ply-binary"
    return Seed(kind, f"ply-{fmt}", data, spec_for(io_files.stacked(mesh["verts"])))


def _g(x: float) -> str:
    return repr(float(x))


def _obj(rng) -> Seed:
    v, nrm, faces = _mesh(rng, 80)
    uv = rng.random((len(v), 2))
    lines = ["# fuzz seed: vertices, normals, texture coordinates, faces", "mtllib none.mtl", "o seed"]
    lines += [f"v {_g(a)} {_g(b)} {_g(c)}" for a, b, c in v]
    lines += [f"vn {a:.6f} {b:.6f} {c:.6f}" for a, b, c in nrm]
    lines += [f"vt {a:.6f} {b:.6f}" for a, b in uv]
    lines += ["g half", "s 1"]
    half = len(faces) // 2
    lines += [f"f {a + 1}/{a + 1}/{a + 1} {b + 1}/{b + 1}/{b + 1} {c + 1}/{c + 1}/{c + 1}" for a, b, c in faces[:half]]
    lines += ["g other"]
    lines += [f"f {a + 1}//{a + 1} {b + 1}//{b + 1} {c + 1}//{c + 1}" for a, b, c in faces[half:-4]]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces[-4:]]
    lines += ["l 1 2 3"]
    return Seed("obj", "obj", ("\n".join(lines) + "\n").encode(), spec_for(v))


def _off(rng, colour: bool) -> Seed:
    v, _, faces = _mesh(rng, 70)
    head = ["COFF" if colour else "OFF", "# fuzz seed", f"{len(v)} {len(faces) + 1} 0"]
    if colour:
        rgba = rng.integers(0, 256, (len(v), 4))
        rows = [f"{_g(a)} {_g(b)} {_g(c)} {r} {g} {b_} {al}" for (a, b, c), (r, g, b_, al) in zip(v, rgba)]
    else:
        rows = [f"{_g(a)} {_g(b)} {_g(c)}" for a, b, c in v]
    rows += [f"3 {a} {b} {c}" for a, b, c in faces]
    rows += ["4 0 1 2 3"]
    return Seed("off", "coff" if colour else "off", ("\n".join(head + rows) + "\n").encode(), spec_for(v))


def _stl(rng, binary: bool) -> Seed:
    v, _, faces = _mesh(rng, 50)
    tri = v[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    if binary:
        rec = np.zeros(len(tri), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
        rec["n"], rec["v"] = normal, tri
        data = b"binary STL written by the fuzz seeds".ljust(80, b" ") + struct.pack("<I", len(tri)) + rec.tobytes()
        return Seed("stl", "stl-binary", data, spec_for(v))
    out = ["solid seed"]
    for nv, t in zip(normal.astype(np.float32), tri.astype(np.float32)):
        out += [f"  facet normal {nv[0]:e} {nv[1]:e} {nv[2]:e}", "    outer loop"]
        out += [f"      vertex {p[0]:e} {p[1]:e} {p[2]:e}" for p in t]
        out += ["    endloop", "  endfacet"]
    out += ["endsolid seed"]
    return Seed("stl", "stl-ascii", ("\n".join(out) + "\n").encode(), spec_for(v))


# -------------------------------------------------------------------------------- point arrays


def _npy(rng, dtype) -> Seed:
    import io as _io

    p = (rng.standard_normal((300, 3)) * 4).astype(dtype)
    buf = _io.BytesIO()
    np.save(buf, p)
    return Seed("npy", f"npy-{np.dtype(dtype).str[1:]}", buf.getvalue(), spec_for(p))


def _npz(rng, compressed: bool) -> Seed:
    import io as _io

    n = 250
    p = rng.standard_normal((n, 3)) * 4
    nrm = rng.standard_normal((n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    arrays = {
        "points": p,
        "normals": nrm.astype(np.float32),
        "attributes/intensity": rng.integers(0, 65536, n).astype(np.uint16),
        "attributes/rgb": rng.integers(0, 256, (n, 3)).astype(np.uint8),
    }
    buf = _io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    data = buf.getvalue()
    with zipfile.ZipFile(_io.BytesIO(data)) as z:
        marks = [(i.header_offset, f"member {i.filename}") for i in z.infolist()]
    return Seed("npz", "npz-deflated" if compressed else "npz-stored", data, spec_for(p), marks)


def _xyz(rng, csv: bool) -> Seed:
    n = 300
    p = rng.standard_normal((n, 3)) * 6
    inten = rng.integers(0, 4096, n)
    if csv:
        rows = ["X,Y,Z,Intensity"] + [f"{a:.4f},{b:.4f},{c:.4f},{i}" for (a, b, c), i in zip(p, inten)]
    else:
        rows = ["# columns: x y z intensity"] + [f"{a:.4f} {b:.4f} {c:.4f} {i}" for (a, b, c), i in zip(p, inten)]
    return Seed("xyz", "csv" if csv else "xyz", ("\n".join(rows) + "\n").encode(), spec_for(np.round(p, 4)))


def _pcd(rng, encoding: str, organized: bool = False) -> Seed:
    width, height = (20, 12) if organized else (260, 1)
    n = width * height
    p = (rng.standard_normal((n, 3)) * 5).astype(np.float32)
    rec = np.zeros(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("label", "<u4")])
    rec["x"], rec["y"], rec["z"] = p.T
    rec["intensity"] = rng.random(n).astype(np.float32)
    rec["label"] = rng.integers(0, 1 << 20, n)
    head = (
        "# .PCD v0.7 - Point Cloud Data file format\n"
        "VERSION 0.7\nFIELDS x y z intensity label\nSIZE 4 4 4 4 4\nTYPE F F F F U\nCOUNT 1 1 1 1 1\n"
        f"WIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {encoding}\n"
    ).encode()
    if encoding == "binary":
        body = rec.tobytes()
    else:
        cols = [[str(v) for v in rec[k]] for k in rec.dtype.names]  # float32 values in their shortest text
        body = "".join(" ".join(row) + "\n" for row in zip(*cols)).encode()
    name = f"pcd-{encoding}" + ("-organized" if organized else "")
    return Seed(f"pcd-{encoding}", name, head + body, spec_for(p))


# ------------------------------------------------------------------------------- LAS, LAZ, COPC


def _las(rng, tmp, name, chunk_size=None, **kw) -> Seed:
    """A LAS or LAZ file by tests/las_files.py's make_las; a LAZ file in chunks of ``chunk_size``
    points (laspy takes lazrs' 50,000: the VLR it asks lazrs for is given that field changed)."""
    import las_files
    import laspy
    import lazrs

    path = os.path.join(tmp, name)
    make = lazrs.LazVlr.new_for_compression
    if chunk_size:

        def chunked(*args, **kwargs):
            body = bytearray(make(*args, **kwargs).record_data())
            struct.pack_into("<I", body, 12, chunk_size)  # the laszip VLR's chunk size
            return lazrs.LazVlr(bytes(body))

        lazrs.LazVlr.new_for_compression = chunked
    try:
        las_files.make_las(path, rng, **kw)
    finally:
        lazrs.LazVlr.new_for_compression = make
    las = laspy.read(path)
    xyz = np.column_stack([las.x, las.y, las.z])
    marks = []
    if path.endswith(".laz"):
        h = las.header
        with open(path, "rb") as f:
            raw = f.read(h.offset_to_point_data)
        (vlr_at,) = struct.unpack_from("<H", raw, 94)  # the header's size: the first VLR follows
        for _ in range(struct.unpack_from("<I", raw, 100)[0]):
            user, size = raw[vlr_at + 2 : vlr_at + 18].rstrip(b"\0"), struct.unpack_from("<H", raw, vlr_at + 20)[0]
            if user == b"laszip encoded":
                vlr = lazrs.LazVlr(raw[vlr_at + 54 : vlr_at + 54 + size])
            vlr_at += 54 + size
        with open(path, "rb") as f:
            f.seek(h.offset_to_point_data)
            table = lazrs.read_chunk_table(f, vlr)
        pos = h.offset_to_point_data + 8
        for k, entry in enumerate(table):
            size = entry[1] if isinstance(entry, tuple) else entry
            marks += [(pos + int(size) // 2, f"middle of LAZ chunk {k}"), (pos + int(size), f"end of LAZ chunk {k}")]
            pos += int(size)
    with open(path, "rb") as f:
        data = f.read()
    fmt = "laz" if name.endswith(".laz") else "las"
    return Seed(fmt, name.rsplit(".", 1)[0], data, spec_for(xyz), marks)


def _copc(rng, tmp) -> Seed:
    """A COPC file written by copclib: a root node holding every 8th point, the rest in the 8 nodes
    of level 1 by octant (point format 7, a WKT CRS)."""
    import copclib as copc
    import las_files
    import laspy

    n = 4000
    origin = (500000.0, 5200000.0, 100.0)
    header = laspy.LasHeader(version="1.4", point_format=laspy.PointFormat(7))
    header.scales = np.array([0.01, 0.01, 0.01])
    header.offsets = np.array(origin)
    las = laspy.LasData(header)
    las_files.fill(las, rng, n, origin)
    las.return_number = rng.integers(1, 4, n)
    rec = np.ascontiguousarray(las.points.array)
    xyz = np.column_stack([las.x, las.y, las.z])
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    path = os.path.join(tmp, "seed.copc.laz")
    cfg = copc.CopcConfigWriter(7, copc.Vector3(*header.scales), copc.Vector3(*header.offsets), las_files.WKT)
    w = copc.FileWriter(path, cfg)
    info = w.copc_config.copc_info
    c, half = (lo + hi) / 2, float((hi - lo).max()) / 2 + 1
    info.center_x, info.center_y, info.center_z, info.halfsize, info.spacing = *c, half, 2 * half / 128
    w.copc_config.las_header.min, w.copc_config.las_header.max = copc.Vector3(*lo), copc.Vector3(*hi)
    root = np.arange(n) % 8 == 0
    w.AddNode(copc.VoxelKey(0, 0, 0, 0), copc.VectorChar(rec[root].view(np.int8)))
    octant = (xyz >= c).astype(int)
    for ix in (0, 1):
        for iy in (0, 1):
            for iz in (0, 1):
                sel = ~root & (octant[:, 0] == ix) & (octant[:, 1] == iy) & (octant[:, 2] == iz)
                if sel.any():
                    w.AddNode(
                        copc.VoxelKey(1, ix, iy, iz), copc.VectorChar(np.ascontiguousarray(rec[sel]).view(np.int8))
                    )
    w.Close()
    with open(path, "rb") as f:
        data = f.read()
    return Seed("copc", "copc", data, spec_for(xyz))


# ------------------------------------------------------------------------------------------ E57


def _quaternion(axis, angle):
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * a])


def _rotation(q):
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _e57(rng, tmp) -> Seed:
    """Two scans written by pye57 with different poses, intensity and colour."""
    import pye57

    path = os.path.join(tmp, "seed.e57")
    world = []
    poses = [
        (_quaternion([1, 1, 1], 2 * np.pi / 3), np.array([1.0, 2.0, 3.0])),
        (_quaternion([0.2, -0.5, 1], 0.7), np.array([-4.0, 5.0, 0.5])),
    ]
    with pye57.E57(path, mode="w") as e:
        for k, ((q, t), n) in enumerate(zip(poses, (300, 220))):
            d: dict[str, Any] = {c: rng.standard_normal(n) * 5 for c in ("cartesianX", "cartesianY", "cartesianZ")}
            d["intensity"] = rng.random(n).astype(np.float32)
            for c in ("colorRed", "colorGreen", "colorBlue"):
                d[c] = rng.integers(0, 256, n).astype(np.uint8)
            e.write_scan_raw(d, name=f"station {k}", rotation=q, translation=t)
            local = np.stack([d[c] for c in ("cartesianX", "cartesianY", "cartesianZ")], 1).astype(np.float32)
            world.append(local @ _rotation(q).T + t)
    with open(path, "rb") as f:
        data = f.read()
    return Seed("e57", "e57", data, spec_for(np.concatenate(world)))


# ----------------------------------------------------------------------------------------- all


def make_seeds(seed: int = 0, formats=None) -> list[Seed]:
    """Every seed file, from one generator seeded with ``seed`` (the same bytes each run).

    Run it in a child process (:func:`fuzz.driver.in_child`): laspy's LAZ writer starts lazrs'
    thread pool, which a process forked afterwards would inherit without its threads."""
    rng = np.random.default_rng(seed)
    wanted = set(formats or FORMATS)
    out: list[Seed] = []
    with tempfile.TemporaryDirectory(prefix="fuzz-seeds-") as tmp:
        makers = {
            "las": lambda: [
                _las(rng, tmp, "las14-pf7-evlr.las", n=2000, evlr=True),
                _las(rng, tmp, "las12-pf3.las", version="1.2", point_format=3, n=800, extra=False),
            ],
            "laz": lambda: [
                _las(rng, tmp, "laz14-pf6-4chunks.laz", chunk_size=500, point_format=6, n=1600),
                _las(rng, tmp, "laz12-pf1.laz", version="1.2", point_format=1, n=700, extra=False, crs=False),
            ],
            "copc": lambda: [_copc(rng, tmp)],
            "pcd-ascii": lambda: [_pcd(rng, "ascii")],
            "pcd-binary": lambda: [_pcd(rng, "binary"), _pcd(rng, "binary", organized=True)],
            "e57": lambda: [_e57(rng, tmp)],
            "ply-ascii": lambda: [_ply(rng, "ascii")],
            "ply-binary": lambda: [_ply(rng, "binary_little_endian"), _ply(rng, "binary_big_endian")],
            "obj": lambda: [_obj(rng)],
            "off": lambda: [_off(rng, False), _off(rng, True)],
            "stl": lambda: [_stl(rng, True), _stl(rng, False)],
            "npy": lambda: [_npy(rng, "<f8"), _npy(rng, "<f4")],
            "npz": lambda: [_npz(rng, False), _npz(rng, True)],
            "xyz": lambda: [_xyz(rng, False), _xyz(rng, True)],
        }
        for fmt in FORMATS:
            seeds = makers[fmt]()  # every maker runs, so a format's seeds do not depend on the others wanted
            if fmt in wanted:
                out += seeds
    return out
