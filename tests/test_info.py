"""metadeform.info and ``metadeform info``: what a file holds, for every format, read from headers
where the format allows; bad files one line each, exit 2."""

from __future__ import annotations

import json

import numpy as np
import pytest

from metadeform import info
from metadeform import io as mio
from metadeform.cli import main

laspy = pytest.importorskip("laspy")
pyproj = pytest.importorskip("pyproj")

UTM = np.array([500000.0, 4000000.0, 10.0])


def las_file(path, rng, version="1.4", point_format=6, epsg=None, n=200, extra=False):
    """A LAS/LAZ file by laspy: UTM-like coordinates, intensity, a CRS when ``epsg``."""
    h = laspy.LasHeader(version=version, point_format=point_format)
    h.scales = [0.01, 0.01, 0.001]
    h.offsets = [500000.0, 4000000.0, 0.0]
    if extra:
        h.add_extra_dim(laspy.ExtraBytesParams(name="normal_like", type="3f4"))
    if epsg is not None:
        h.add_crs(pyproj.CRS.from_epsg(epsg))
    las = laspy.LasData(h)
    pts = np.round(rng.random((n, 3)) * [900, 800, 50], 2) + UTM
    las.x, las.y, las.z = pts.T
    las.intensity = rng.integers(0, 60000, n)
    las.write(str(path))
    return pts


def run_cli(*args, capsys=None):
    code = main(["info", *map(str, args)])
    out = capsys.readouterr() if capsys is not None else None
    return code, out


def test_las_with_wkt_in_metres(tmp_path, rng):
    pts = las_file(tmp_path / "utm.las", rng, epsg=32615, extra=True)
    d = info.describe(tmp_path / "utm.las")
    assert (d["format"], d["version"], d["points"]) == ("las", "1.4", 200)
    assert d["bounds"]["source"] == "header"
    assert np.allclose(d["bounds"]["min"], pts.min(axis=0)) and np.allclose(d["bounds"]["max"], pts.max(axis=0))
    assert d["nonfinite"] is None and d["coordinates"] == "int32 x scale + offset"
    las = d["las"]
    assert las["point_format"] == 6 and las["scales"] == [0.01, 0.01, 0.001] and las["offsets"][:2] == UTM[:2].tolist()
    assert not las["compressed"] and not las["copc"] and las["extra_bytes"] == ["normal_like"]
    assert las["global_encoding"] & 16  # WKT
    assert {(v["user_id"], v["record_id"]) for v in las["vlrs"]} >= {("LASF_Projection", 2112)}
    c = d["crs"]
    assert (c["epsg"], c["geographic"], c["source"]) == (32615, False, "WKT")
    assert c["name"] == "WGS 84 / UTM zone 15N" and c["units"] == ["metre", "metre", "metre"] and c["warning"] is None
    # every attribute with its type, named as the reader names them (the names a mask uses)
    with mio.open(tmp_path / "utm.las") as r:
        assert list(d["attributes"]) == list(r.attributes)
    assert d["attributes"]["intensity"] == "uint16" and d["attributes"]["gps_time"] == "float64"
    assert d["attributes"]["normal_like"] == "float32[3]"
    text = info.text(d)
    assert text.splitlines()[0].startswith(f"{tmp_path / 'utm.las'}: LAS 1.4, point format 6")
    assert "WGS 84 / UTM zone 15N (EPSG:32615), from its WKT; units metre (x, y, z)" in text
    assert "scale 0.01 0.01 0.001, offset 500000.0 4000000.0 0.0" in text
    assert "LASF_Projection/2112" in text and "global encoding 16 (CRS as WKT)" in text
    json.dumps(d, allow_nan=False)


def test_laz_12_with_geotiff_keys_in_us_feet(tmp_path, rng):
    las_file(tmp_path / "ft.laz", rng, version="1.2", point_format=3, epsg=2277)
    d = info.describe(tmp_path / "ft.laz")
    assert (d["version"], d["las"]["point_format"], d["las"]["compressed"]) == ("1.2", 3, True)
    c = d["crs"]
    assert (c["epsg"], c["source"]) == (2277, "GeoTIFF keys")
    assert c["units"][:2] == ["US survey foot", "US survey foot"]
    assert {"red", "green", "blue"} <= set(d["attributes"])
    assert "LAZ" in info.text(d).splitlines()[0]


def test_a_mislabelled_crs_is_warned_and_a_missing_one_said(tmp_path, rng):
    las_file(tmp_path / "wrong.las", rng, epsg=4326)  # WGS 84 lon/lat on coordinates in metres
    d = info.describe(tmp_path / "wrong.las")
    assert d["crs"]["geographic"] and d["crs"]["units"][:2] == ["degree", "degree"]
    assert "far outside that range" in d["crs"]["warning"]
    text = " ".join(info.text(d).split())  # (wrapped)
    assert "crs WGS 84 (EPSG:4326), from its WKT; units x degree, y degree, z metre warning: its CRS" in text
    lo, hi = d["bounds"]["min"][2], d["bounds"]["max"][2]
    assert f"z {lo:.3f} .. {hi:.3f} (the header's)" in info.text(d)  # in the digits of the scale (0.001)
    las_file(tmp_path / "none.las", rng)
    d = info.describe(tmp_path / "none.las")
    assert d["crs"] is None and "none recorded" in info.text(d)


def test_a_copc_file_shows_its_octree(tmp_path, rng):
    pytest.importorskip("copclib")
    las_file(tmp_path / "utm.las", rng, epsg=32615, n=5000)
    mio.write(mio.read(tmp_path / "utm.las"), tmp_path / "utm.copc.laz")  # copclib's octree
    d = info.describe(tmp_path / "utm.copc.laz")
    assert d["format"] == "copc" and d["las"]["copc"] and d["crs"]["epsg"] == 32615
    ci = d["las"]["copc_info"]
    with laspy.CopcReader.open(str(tmp_path / "utm.copc.laz")) as r:
        assert ci["center"] == list(r.copc_info.center) and ci["halfsize"] == r.copc_info.halfsize
    assert ci["root_page_points"] == 5000
    assert "copc         octree center" in info.text(d)


def test_copc_is_named(tmp_path, rng):
    from las_files import make_copc

    path = make_copc(tmp_path / "c.copc.laz", rng)
    d = info.describe(path)
    assert d["las"]["copc"] and d["las"]["compressed"] and ", COPC" in info.text(d).splitlines()[0]


PLY = b"""ply
format ascii 1.0
comment made by a scanner
comment units mm
obj_info calibration 0.998 1.002
element vertex 4
property float x
property float y
property float z
property uchar red
element face 2
property list uchar int vertex_indices
element camera 1
property double focal
end_header
0 0 0 10
1 0 0 20
0 1 0 30
nan 0 1 40
3 0 1 2
3 1 2 3
35.0
"""


def test_ply_elements_comments_and_obj_info(tmp_path):
    (tmp_path / "m.ply").write_bytes(PLY)
    d = info.describe(tmp_path / "m.ply")
    assert (d["format"], d["version"], d["points"], d["faces"]) == ("ply", "1.0", 4, 2)
    assert d["bounds"] == {"min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 0.0], "source": "points"}
    assert d["nonfinite"] == 1 and d["coordinates"] == "float32"
    assert d["attributes"] == {"red": "uint8"}
    ply = d["ply"]
    assert ply["encoding"] == "ascii"
    assert ply["comments"] == ["made by a scanner", "units mm"] and ply["obj_info"] == ["calibration 0.998 1.002"]
    assert [(e["name"], e["count"]) for e in ply["elements"]] == [("vertex", 4), ("face", 2), ("camera", 1)]
    assert ply["elements"][1]["properties"] == {"vertex_indices": "list of int32 (uint8 count)"}
    text = info.text(d)
    assert "element      camera x 1: focal float64" in text and "obj_info     calibration 0.998 1.002" in text
    assert "points       4, 2 faces (1 with NaN or infinite coordinates)" in text


def test_pcd_header(tmp_path, rng):
    g = mio.Geometry(
        rng.random((30, 3)).astype(np.float32),
        rng.random((30, 3)).astype(np.float32),
        attributes={"intensity": np.arange(30, dtype=np.uint16), "rgb": np.zeros((30, 3), np.uint8)},
    )
    mio.write(g, tmp_path / "p.pcd")
    d = info.describe(tmp_path / "p.pcd")
    assert (d["format"], d["version"], d["points"], d["normals"]) == ("pcd", "0.7", 30, True)
    pcd = d["pcd"]
    assert pcd["fields"][:3] == ["x", "y", "z"] and pcd["data"] in ("binary", "binary_compressed", "ascii")
    assert (pcd["width"], pcd["height"]) == (30, 1) and pcd["viewpoint"] == [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    assert d["attributes"] == {"intensity": "uint16", "rgb": "uint8[3]"}
    assert np.allclose(d["bounds"]["min"], g.points.min(axis=0)) and np.allclose(
        d["bounds"]["max"], g.points.max(axis=0)
    )
    assert "fields       x F4, y F4, z F4" in info.text(d)


def test_text_columns_npz_npy_and_meshes(tmp_path, rng):
    (tmp_path / "t.csv").write_text('"X","Y","Z","Intensity"\n1.000,2.000,3.000,7.000\n4.000,-5.000,6.500,8.000\n')
    d = info.describe(tmp_path / "t.csv")
    assert (d["format"], d["points"], d["coordinates"]) == ("xyz", 2, "float64")
    assert d["bounds"]["min"] == [1.0, -5.0, 3.0] and d["bounds"]["max"] == [4.0, 2.0, 6.5]
    assert d["xyz"] == {"columns": ["x", "y", "z", "Intensity"], "delimiter": ","}
    assert d["attributes"] == {"Intensity": "float64"}
    assert "columns      x y z Intensity (separated by commas)" in info.text(d)
    g = mio.Geometry(rng.random((5, 3)), metadata={"las/header": b"{}"}, attributes={"a": np.arange(5)})
    mio.write(g, tmp_path / "g.npz")
    d = info.describe(tmp_path / "g.npz")
    assert d["npz"] == {"metadata": ["las/header"], "other_members": []} and d["attributes"] == {"a": "int64"}
    np.save(tmp_path / "p.npy", np.zeros((0, 3), np.float32))
    d = info.describe(tmp_path / "p.npy")
    assert (d["points"], d["bounds"]) == (0, None) and "none (no points)" in info.text(d)
    (tmp_path / "m.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 2\nf 1 2 3\n")
    d = info.describe(tmp_path / "m.obj")
    assert (d["points"], d["faces"], d["bounds"]["max"]) == (3, 1, [1.0, 1.0, 2.0])


def e57_file(path, rng):
    """Two posed scans (pye57) and an image (libe57) in one file."""
    pye57 = pytest.importorskip("pye57")
    lib = pye57.libe57
    with pye57.E57(str(path), mode="w") as e:
        for k, (q, t) in enumerate([([1.0, 0, 0, 0], [0.0, 0, 0]), ([0.0, 0, 0, 1.0], [10.0, 0, 2])]):
            n = 50 + k
            d = {c: rng.standard_normal(n) for c in ("cartesianX", "cartesianY", "cartesianZ")}
            d["intensity"] = rng.random(n).astype(np.float32)
            e.write_scan_raw(d, name=f"station {k}", rotation=np.array(q), translation=np.array(t))
        imf = e.image_file
        images = imf.root()["images2D"]  # pye57 made it, empty
        image = lib.StructureNode(imf)
        image.set("guid", lib.StringNode(imf, "{image-0}"))
        image.set("name", lib.StringNode(imf, "north"))
        pin = lib.StructureNode(imf)
        blob = lib.BlobNode(imf, 64)
        pin.set("jpegImage", blob)
        pin.set("imageWidth", lib.IntegerNode(imf, 8))
        pin.set("imageHeight", lib.IntegerNode(imf, 4))
        image.set("pinholeRepresentation", pin)
        images.append(image)
        blob.write(np.arange(64, dtype=np.uint8), 0, 64)


def test_e57_scans_poses_and_images(tmp_path, rng):
    e57_file(tmp_path / "s.e57", rng)
    d = info.describe(tmp_path / "s.e57")
    g = mio.read(tmp_path / "s.e57")
    assert (d["format"], d["version"], d["points"], d["normals"]) == ("e57", "1.0", 101, False)
    assert d["bounds"]["min"] == g.points.min(axis=0).tolist() and d["bounds"]["max"] == g.points.max(axis=0).tolist()
    assert d["attributes"] == {k: v.dtype.name for k, v in g.attributes.items()}
    scans = d["e57"]["scans"]
    assert [(s["name"], s["points"]) for s in scans] == [("station 0", 50), ("station 1", 51)]
    assert scans[1]["pose"] == {
        "rotation": {"w": 0.0, "x": 0.0, "y": 0.0, "z": 1.0},
        "translation": {"x": 10.0, "y": 0.0, "z": 2.0},
    }
    assert scans[0]["fields"]["intensity"] == "single float"
    assert d["e57"]["images"] == [
        {
            "name": "north",
            "guid": "{image-0}",
            "scan_guid": None,
            "representation": "pinhole",
            "image": "jpeg",
            "bytes": 64,
            "width": 8,
            "height": 4,
        }
    ]
    text = info.text(d)
    assert "scan 1       'station 1'" in text and "translation 10.0 0.0 2.0" in text
    assert "image 0      'north' {image-0}: pinhole jpeg, 64 bytes, 8 x 4 pixels" in text
    json.dumps(d, allow_nan=False)


def test_cli_text_json_and_bad_files(tmp_path, rng, capsys):
    las_file(tmp_path / "a.las", rng, epsg=32615)
    (tmp_path / "m.ply").write_bytes(PLY)
    (tmp_path / "bad.las").write_bytes(b"LASF" + bytes(50))
    (tmp_path / "trunc.ply").write_bytes(PLY[:40])
    code, out = run_cli(tmp_path / "a.las", tmp_path / "m.ply", capsys=capsys)
    assert code == 0 and out.err == ""
    assert out.out.count("\n\n") == 1 and "crs          WGS 84 / UTM zone 15N" in out.out
    code, out = run_cli(tmp_path / "a.las", tmp_path / "m.ply", "--json", capsys=capsys)
    lines = out.out.splitlines()
    assert code == 0 and [json.loads(ln)["format"] for ln in lines] == ["las", "ply"]
    # bad files: one line each on stderr, naming the file; the others still described; exit 2
    code, out = run_cli(
        tmp_path / "bad.las",
        tmp_path / "a.las",
        tmp_path / "missing.ply",
        tmp_path / "trunc.ply",
        "--json",
        capsys=capsys,
    )
    assert code == 2
    assert [json.loads(ln)["file"] for ln in out.out.splitlines()] == [str(tmp_path / "a.las")]
    errors = out.err.splitlines()
    assert len(errors) == 3 and all(e.startswith("metadeform: error: ") for e in errors)
    for e, name in zip(errors, ("bad.las", "missing.ply", "trunc.ply")):
        assert str(tmp_path / name) in e
    assert "no such file" in errors[1]
    code, out = run_cli(tmp_path / "notes.doc", capsys=capsys)
    assert code == 2 and "cannot read a file with extension '.doc'" in out.err
