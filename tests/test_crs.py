"""Coordinate reference systems (metadeform.crs): a file's CRS read from LAS/LAZ (WKT, GeoTIFF keys),
a spec's ``"crs"``, the transform there and back, ``--crs``, and the warnings and refusals.

Every file is made here with laspy (LAS 1.2 with GeoTIFF keys, LAS 1.4 with WKT) in US survey
feet, international feet and metres; the expected coordinates come from numpy (the unit factors and
tests/reference.py), pyproj only where a projection changes (lon/lat to UTM).
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

laspy = pytest.importorskip("laspy")
pyproj = pytest.importorskip("pyproj")

from reference import reference_displacement  # noqa: E402

from metadeform import batch  # noqa: E402
from metadeform.cli import main  # noqa: E402
from metadeform.crs import coordinates, parse_crs, read_crs, transform  # noqa: E402
from metadeform.errors import FormatError, InputError, MetadeformWarning, SpecError  # noqa: E402
from metadeform.process import deform_file  # noqa: E402

FT_US = 1200.0 / 3937.0  # metres per US survey foot
FT = 0.3048  # metres per international foot
SCALE = 0.01
RADIUS, PLATEAU = 200.0, 100.0  # metres
OFFSET = [3.0, -2.0, 5.0]  # metres


def run(args, capsys):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def to_projected(crs, lon, lat):
    return np.array(pyproj.Transformer.from_crs("EPSG:4326", crs, always_xy=True).transform(lon, lat))


def make_las(path, crs, xyz, version="1.2", point_format=3, geo_keys=()):
    """A LAS file of ``xyz`` (scale 0.01) recording ``crs`` (None: no CRS) with laspy's add_crs:
    GeoTIFF keys for LAS 1.2, WKT for point formats >= 6; ``geo_keys``: (id, value) GeoTIFF keys
    added to the key directory."""
    h = laspy.LasHeader(version=version, point_format=point_format)
    h.scales = [SCALE] * 3
    h.offsets = np.floor(xyz.min(axis=0))
    if crs is not None:
        h.add_crs(pyproj.CRS(crs))
    if geo_keys:
        from laspy.vlrs.known import GeoKeyEntryStruct

        d = h.vlrs.get("GeoKeyDirectoryVlr")[0]
        for key, value in geo_keys:
            d.geo_keys.append(GeoKeyEntryStruct(key, 0, 1, value))
        d.geo_keys_header.number_of_keys = len(d.geo_keys)
    las = laspy.LasData(h)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    las.intensity = np.arange(len(xyz)) % 65536
    las.write(str(path))
    return path


def tile(rng, centre, unit, n=6000):
    """Points in a 1 km square (in ``unit`` metres per unit) around ``centre`` (file units), none
    within 1 m of the constraint's radius (so that which points move is not a rounding question)."""
    half = 500.0 / unit
    xyz = np.column_stack(
        [rng.uniform(-half, half, n), rng.uniform(-half, half, n), rng.uniform(100.0, 150.0, n) / unit]
    )
    xyz[:, :2] += centre
    r = np.linalg.norm((xyz - np.array([*centre, 125.0 / unit])) * unit, axis=1)
    return xyz[np.abs(r - RADIUS) > 1.0]


def point_spec(centre_m, crs=None, offset=OFFSET):
    spec = {
        "constraints": [
            {
                "kind": "point",
                "center": [float(v) for v in centre_m],
                "radius": RADIUS,
                "plateau": PLATEAU,
                "potential": "linear",
                "offset": offset,
            }
        ]
    }
    if crs is not None:
        spec["crs"] = crs
    return spec


def write_spec(tmp_path, spec, name="spec.json"):
    p = tmp_path / name
    p.write_text(json.dumps(spec))
    return p


def records(path):
    las = laspy.read(str(path))
    return las, las.points.array


# ------------------------------------------------------------------------------------ read_crs


def test_read_crs_geotiff_keys_us_feet(tmp_path, rng):
    xyz = tile(rng, to_projected("EPSG:2277", -97.7, 30.3), FT_US)
    fc = read_crs(make_las(tmp_path / "a.las", "EPSG:2277", xyz))
    assert (fc.epsg, fc.code, fc.source, fc.geographic) == (2277, "EPSG:2277", "GeoTIFF keys", False)
    assert fc.units == ("US survey foot",) * 3 and fc.vertical == "assumed"
    assert fc.name == "NAD83 / Texas Central (ftUS)"
    assert fc.warning([xyz.min(axis=0), xyz.max(axis=0)]) is None


def test_read_crs_wkt_compound(tmp_path, rng):
    xyz = tile(rng, to_projected("EPSG:6588", -95.4, 29.8), FT_US)
    fc = read_crs(make_las(tmp_path / "a.las", "EPSG:6588+6360", xyz, version="1.4", point_format=6))
    assert (fc.source, fc.code, fc.epsg) == ("WKT", "EPSG:6588+6360", None)
    assert fc.units == ("US survey foot",) * 3 and fc.vertical == "vertical CRS"
    assert fc.height_datum == "North American Vertical Datum 1988"


def test_read_crs_geotiff_vertical_keys(tmp_path, rng):
    xyz = tile(rng, to_projected("EPSG:2277", -97.7, 30.3), FT_US)
    units = read_crs(make_las(tmp_path / "u.las", "EPSG:2277", xyz, geo_keys=[(4099, 9001)]))
    assert units.units == ("US survey foot", "US survey foot", "metre")
    assert units.vertical == "GeoTIFF vertical units" and units.factors[2] == 1.0
    vcs = read_crs(make_las(tmp_path / "v.las", "EPSG:2277", xyz, geo_keys=[(4096, 6360)]))
    assert vcs.crs.is_compound and [c.to_epsg() for c in vcs.crs.sub_crs_list] == [2277, 6360]
    assert vcs.units[2] == "US survey foot" and vcs.height_datum == "North American Vertical Datum 1988"


def test_read_crs_none(tmp_path, rng):
    xyz = tile(rng, (1000.0, 2000.0), 1.0)
    assert read_crs(make_las(tmp_path / "a.las", None, xyz)) is None
    assert read_crs(tmp_path / "a.ply") is None  # not a LAS file: no record to read


def test_read_crs_checks_the_header_first(tmp_path, rng):
    """A header whose counts do not fit the file is refused before laspy reads its VLRs (one byte
    deleted from a LAS 1.2 header made laspy loop over 16 million records for minutes)."""
    xyz = tile(rng, to_projected("EPSG:2277", -97.7, 30.3), FT_US)
    data = make_las(tmp_path / "a.las", "EPSG:2277", xyz).read_bytes()
    bad = tmp_path / "bad.las"
    bad.write_bytes(data[:61] + data[62:])
    with pytest.raises(FormatError, match=r"bad.las: truncated: the point data should start at byte \d+, the file"):
        read_crs(bad)


def test_geographic_units(tmp_path):
    xyz = np.array([[-97.7, 30.3, 150.0], [-97.69, 30.31, 151.0]])
    fc = read_crs(make_las(tmp_path / "g.las", "EPSG:4326", xyz))
    assert fc.geographic and fc.units == ("degree", "degree", "metre") and fc.epsg == 4326
    assert fc.warning([xyz.min(axis=0), xyz.max(axis=0)]) is None
    msg = fc.warning([[500000.0, 4.2e6, 0.0], [501000.0, 4.201e6, 10.0]])
    assert "WGS 84" in msg and "EPSG:4326" in msg and "\n" not in msg


# ---------------------------------------------------------------------- a metre spec, feet files


CASES = {
    # file CRS, how it is recorded (LAS version, point format), metres per file unit, the spec's CRS
    "us-feet-geotiff": ("EPSG:2277", ("1.2", 3), FT_US, "EPSG:32139", (-97.7, 30.3)),
    "intl-feet-wkt": ("EPSG:2994", ("1.4", 6), FT, "EPSG:2993", (-122.6, 45.5)),
    "metres-wkt": ("EPSG:32139", ("1.4", 6), 1.0, "EPSG:32139", (-97.7, 30.3)),
}


@pytest.mark.parametrize("case", list(CASES))
def test_metre_spec_moves_the_points_within_the_metre_radius(case, tmp_path, rng, capsys):
    file_crs, (version, pf), unit, spec_crs, (lon, lat) = CASES[case]
    centre = to_projected(file_crs, lon, lat)
    xyz = tile(rng, centre, unit)
    src = make_las(tmp_path / "in.las", file_crs, xyz, version=version, point_format=pf)
    a, ra = records(src)
    old = np.column_stack([a.x, a.y, a.z])  # as stored (quantized)
    # the spec's centre, in metres: the file's centre through pyproj (the projections' false
    # eastings are rounded differently in feet and metres: 1e-4 m apart)
    c_m = np.array([*pyproj.Transformer.from_crs(file_crs, spec_crs, always_xy=True).transform(*centre), 125.0])
    spec = write_spec(tmp_path, point_spec(c_m, spec_crs))
    src_bytes = src.read_bytes()
    code, out, err = run(["deform", spec, src, "-o", tmp_path / "out.las"], capsys)
    assert code == 0 and err == "", err
    assert src.read_bytes() == src_bytes  # the input is never modified
    b, rb = records(tmp_path / "out.las")

    # numpy: the points in metres (unit factor; the 1e-4 m between the two projections is far
    # below the 1 m left around the radius), their displacement by the reference formula
    tr = pyproj.Transformer.from_crs(file_crs, spec_crs, always_xy=True)
    shift = np.array([*tr.transform(*centre), 0.0]) - np.array([*centre, 0.0]) * unit
    p_m = old * unit + shift
    within = np.linalg.norm(p_m - c_m, axis=1) < RADIUS
    moved = (ra["X"] != rb["X"]) | (ra["Y"] != rb["Y"]) | (ra["Z"] != rb["Z"])
    assert within.sum() > 100 and (~within).sum() > 100
    np.testing.assert_array_equal(moved, within)
    assert f"{len(xyz)} points, {int(within.sum())} moved" in out

    # the unmoved points keep their bytes, every dimension
    assert rb[~moved].tobytes() == ra[~moved].tobytes()
    # the moved ones: the numpy displacement in metres, back in file units, to half a quantum
    d_m = reference_displacement(point_spec(c_m), p_m[within])
    expected = old[within] + d_m / unit
    new = np.column_stack([b.x, b.y, b.z])[within]
    assert np.abs(new - expected).max() <= 0.5 * SCALE + 1e-6
    # the other dimensions of the moved points are untouched
    np.testing.assert_array_equal(b.intensity, a.intensity)


def test_api_metre_spec_on_feet_file_report(tmp_path, rng):
    centre = to_projected("EPSG:2277", -97.7, 30.3)
    src = make_las(tmp_path / "in.las", "EPSG:2277", tile(rng, centre, FT_US))
    c_m = [*pyproj.Transformer.from_crs("EPSG:2277", "EPSG:32139", always_xy=True).transform(*centre), 125.0]
    r = deform_file(point_spec(c_m, "EPSG:32139"), src, tmp_path / "out.laz")
    assert r.moved > 100 and r.streamed
    assert r.crs == (
        "EPSG:2277 NAD83 / Texas Central (ftUS) from its GeoTIFF keys -> EPSG:32139 NAD83 / Texas Central (the spec's)"
    )


# ----------------------------------------------------------------------------- vertical units


@pytest.mark.parametrize(
    "file_crs, spec_crs, z_unit",
    [
        ("EPSG:2277+5703", "EPSG:32139", 1.0),  # heights in metres in a feet CRS: left as they are
        ("EPSG:6588+6360", "EPSG:6587+5703", FT_US),  # NAVD88 in US feet -> NAVD88 in metres
        ("EPSG:6588", "EPSG:6587+5703", FT_US),  # a 2D feet CRS: heights in its unit
    ],
)
def test_vertical_units(file_crs, spec_crs, z_unit, tmp_path, rng):
    horizontal = file_crs.split("+")[0]
    lonlat = (-97.7, 30.3) if horizontal == "EPSG:2277" else (-95.4, 29.8)
    centre = to_projected(horizontal, *lonlat)
    xyz = tile(rng, centre, FT_US)
    xyz[:, 2] *= FT_US / z_unit  # heights 100..150 m in the file's height unit
    src = make_las(tmp_path / "in.las", file_crs, xyz, version="1.4", point_format=6)
    assert read_crs(src).factors[2] == pytest.approx(z_unit, rel=1e-15)
    tr = pyproj.Transformer.from_crs(horizontal, spec_crs.split("+")[0], always_xy=True)
    c_m = [*tr.transform(*centre), 125.0]
    r = deform_file(point_spec(c_m, spec_crs, offset=[0.0, 0.0, 2.0]), src, tmp_path / "out.las")
    a, b = laspy.read(str(src)), laspy.read(str(tmp_path / "out.las"))
    inner = np.flatnonzero((a.Z != b.Z) & (np.hypot(*(np.column_stack([a.x, a.y]) - centre).T) * FT_US < 90))
    assert r.moved > 0 and inner.size > 10
    # within the plateau, every point rises by exactly 2 m, in the file's height unit
    np.testing.assert_allclose(b.z[inner] - a.z[inner], 2.0 / z_unit, atol=SCALE / 2 + 1e-9)
    np.testing.assert_array_equal(b.X[inner], a.X[inner])


def test_different_vertical_datums_refused(tmp_path, rng, capsys):
    centre = to_projected("EPSG:6588", -95.4, 29.8)
    src = make_las(tmp_path / "in.las", "EPSG:6588+6360", tile(rng, centre, FT_US), version="1.4", point_format=6)
    spec = write_spec(tmp_path, point_spec([0, 0, 0], "EPSG:6587+3855"))
    code, _, err = run(["deform", spec, src, "-o", tmp_path / "out.las"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "cannot convert heights" in err and "different vertical datums" in err
    assert not (tmp_path / "out.las").exists()


# ------------------------------------------------------------------- geographic and mislabelled


def lonlat_tile(rng, n=3000):
    return np.column_stack([rng.uniform(-93.01, -92.99, n), rng.uniform(44.99, 45.01, n), rng.uniform(250.0, 260.0, n)])


def test_geographic_file_refused_without_spec_crs(tmp_path, rng, capsys):
    h = laspy.LasHeader(version="1.2", point_format=3)
    h.scales, h.offsets = [1e-7, 1e-7, 0.01], [-93.0, 45.0, 0.0]
    h.add_crs(pyproj.CRS("EPSG:4326"))
    las = laspy.LasData(h)
    xyz = lonlat_tile(rng)
    las.x, las.y, las.z = xyz.T
    las.write(str(tmp_path / "ll.las"))
    spec = write_spec(tmp_path, point_spec([-93.0, 45.0, 255.0]))
    code, _, err = run(["deform", spec, tmp_path / "ll.las", "-o", tmp_path / "out.las"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "EPSG:4326 WGS 84" in err and "longitude/latitude" in err and 'add "crs" to the spec' in err
    assert "reproject" in err and not (tmp_path / "out.las").exists()


def test_geographic_file_with_spec_crs(tmp_path, rng):
    h = laspy.LasHeader(version="1.2", point_format=3)
    h.scales, h.offsets = [1e-7, 1e-7, 0.01], [-93.0, 45.0, 0.0]
    h.add_crs(pyproj.CRS("EPSG:4326"))
    las = laspy.LasData(h)
    las.x, las.y, las.z = lonlat_tile(rng).T
    las.write(str(tmp_path / "ll.las"))
    a = laspy.read(str(tmp_path / "ll.las"))
    utm = pyproj.Transformer.from_crs("EPSG:4326", "EPSG:32615", always_xy=True)
    c_m = [*utm.transform(-93.0, 45.0), 255.0]
    r = deform_file(point_spec(c_m, "EPSG:32615"), tmp_path / "ll.las", tmp_path / "out.las")
    b = laspy.read(str(tmp_path / "out.las"))
    e, n = utm.transform(np.asarray(a.x), np.asarray(a.y))
    dist = np.linalg.norm(np.column_stack([e, n, a.z]) - c_m, axis=1)
    moved = (a.X != b.X) | (a.Y != b.Y) | (a.Z != b.Z)
    sure = np.abs(dist - RADIUS) > 1.0
    np.testing.assert_array_equal(moved[sure], dist[sure] < RADIUS)
    assert r.moved == moved.sum() > 100
    # a plateau point moved by OFFSET metres: back in degrees, as pyproj has it
    i = int(np.argmin(dist))
    x2, y2 = utm.transform(b.x[i], b.y[i])
    assert x2 - e[i] == pytest.approx(OFFSET[0], abs=0.02) and y2 - n[i] == pytest.approx(OFFSET[1], abs=0.02)


def test_mislabelled_file_warned_and_deformed_in_its_own_coordinates(tmp_path, rng, capsys):
    xyz = tile(rng, (500000.0, 4.98e6), 1.0)  # UTM metres, recorded as WGS 84
    src = make_las(tmp_path / "bad.las", "EPSG:4326", xyz)
    c = [500000.0, 4.98e6, 125.0]
    spec = write_spec(tmp_path, point_spec(c))
    code, _out, err = run(["deform", spec, src, "-o", tmp_path / "out.las"], capsys)
    assert code == 0
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("metadeform: warning: ")
    assert "EPSG:4326 WGS 84" in err and "probably wrong" in err
    a, b = laspy.read(str(src)), laspy.read(str(tmp_path / "out.las"))
    dist = np.linalg.norm(np.column_stack([a.x, a.y, a.z]) - c, axis=1)
    np.testing.assert_array_equal((a.X != b.X) | (a.Y != b.Y) | (a.Z != b.Z), dist < RADIUS)


def test_crs_option_overrides_a_las_record(tmp_path, rng, capsys):
    centre = to_projected("EPSG:2277", -97.7, 30.3)
    src = make_las(tmp_path / "in.las", "EPSG:32139", tile(rng, centre, FT_US))  # records metres: wrong
    c_m = [*pyproj.Transformer.from_crs("EPSG:2277", "EPSG:32139", always_xy=True).transform(*centre), 125.0]
    spec = write_spec(tmp_path, point_spec(c_m, "EPSG:32139"))
    code, _out, err = run(["deform", spec, src, "-o", tmp_path / "o.las", "--crs", "EPSG:2277"], capsys)
    assert code == 0 and err == ""
    a, b = laspy.read(str(src)), laspy.read(str(tmp_path / "o.las"))
    dist = np.linalg.norm((np.column_stack([a.x, a.y]) - centre) * FT_US, axis=1)
    dist = np.hypot(dist, a.z * FT_US - 125.0)
    np.testing.assert_array_equal((a.X != b.X) | (a.Y != b.Y) | (a.Z != b.Z), dist < RADIUS)
    r = deform_file(point_spec(c_m, "EPSG:32139"), src, tmp_path / "o2.las", file_crs="EPSG:2277")
    assert r.crs.startswith("EPSG:2277 NAD83 / Texas Central (ftUS) from --crs ->")


def test_help_says_crs_overrides(capsys):
    with pytest.raises(SystemExit):
        main(["deform", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "--crs CRS" in out and "overrides the CRS a LAS/LAZ/COPC file records" in out


# ------------------------------------------------------------------------------- --crs on a PLY


def write_ply(path, xyz, normals=None):
    cols = [xyz] if normals is None else [xyz, normals]
    names = ["x", "y", "z"] + ([] if normals is None else ["nx", "ny", "nz"])
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {len(xyz)}"]
    head += [f"property double {n}" for n in names] + ["end_header", ""]
    path.write_bytes("\n".join(head).encode() + np.hstack(cols).astype("<f8").tobytes())
    return path


def read_ply(path, k=3):
    data = path.read_bytes()
    body = data[data.index(b"end_header\n") + len(b"end_header\n") :]
    return np.frombuffer(body, dtype="<f8").reshape(-1, k)


def test_crs_option_on_a_ply(tmp_path, rng, capsys):
    centre = to_projected("EPSG:2277", -97.7, 30.3)
    xyz = tile(rng, centre, FT_US)
    src = write_ply(tmp_path / "scan.ply", xyz)
    c_m = [*pyproj.Transformer.from_crs("EPSG:2277", "EPSG:32139", always_xy=True).transform(*centre), 125.0]
    spec = write_spec(tmp_path, point_spec(c_m, "EPSG:32139"))
    code, out, err = run(["deform", spec, src, "-o", tmp_path / "out.ply", "--crs", "EPSG:2277"], capsys)
    assert code == 0 and err == ""
    new = read_ply(tmp_path / "out.ply")
    dist = np.linalg.norm(np.column_stack([(xyz[:, :2] - centre) * FT_US, xyz[:, 2] * FT_US - 125.0]), axis=1)
    moved = (new != xyz).any(axis=1)
    np.testing.assert_array_equal(moved, dist < RADIUS)
    assert new[~moved].tobytes() == xyz[~moved].tobytes()
    # inside the plateau: the offset in metres, in US feet
    plateau = dist < PLATEAU - 1
    np.testing.assert_allclose(
        new[plateau] - xyz[plateau], np.tile(np.array(OFFSET) / FT_US, (plateau.sum(), 1)), atol=2e-6
    )

    # without --crs: taken in the spec's CRS, said in one line, and then no region meets it
    code, out, err = run(["deform", spec, src, "-o", tmp_path / "out2.ply"], capsys)
    lines = err.strip().splitlines()
    assert code == 0 and len(lines) == 2 and "records no CRS" in lines[0] and "--crs" in lines[0]
    assert "no constraint's region" in lines[1] and "0 moved" in out


def test_normals_carried_through_the_transform(tmp_path, rng):
    centre = to_projected("EPSG:2277", -97.7, 30.3)
    xyz = tile(rng, centre, FT_US, n=2000)
    nrm = rng.normal(size=xyz.shape)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    src = write_ply(tmp_path / "n.ply", xyz, nrm)
    c_m = [*pyproj.Transformer.from_crs("EPSG:2277", "EPSG:32139", always_xy=True).transform(*centre), 125.0]
    deform_file(point_spec(c_m, "EPSG:32139"), src, tmp_path / "out.ply", file_crs="EPSG:2277")
    out = read_ply(tmp_path / "out.ply", 6)
    moved = (out[:, :3] != xyz).any(axis=1)
    assert out[~moved].tobytes() == np.hstack([xyz, nrm])[~moved].tobytes()
    # US feet -> metres is a scaling (and a translation): the normals are those the deformation
    # gives in metres
    from metadeform import Deformer

    shift = np.array([*c_m[:2], 0.0]) - np.array([*centre, 0.0]) * FT_US
    _, expect = Deformer.from_spec(point_spec(c_m)).deform_with_normals(xyz * FT_US + shift, nrm)
    np.testing.assert_allclose(np.linalg.norm(out[:, 3:], axis=1), 1.0, atol=1e-12)
    turned = (out[:, 3:] != nrm).any(axis=1)
    assert turned.sum() > 10
    np.testing.assert_allclose(out[turned, 3:], expect[turned], atol=1e-6)


# ----------------------------------------------------------------------------- no region meets


def test_no_region_meets_the_file_warns(tmp_path, rng, capsys):
    centre = to_projected("EPSG:2277", -97.7, 30.3)
    src = make_las(tmp_path / "ft.las", "EPSG:2277", tile(rng, centre, FT_US))
    c_m = [*pyproj.Transformer.from_crs("EPSG:2277", "EPSG:32139", always_xy=True).transform(*centre), 125.0]
    spec = write_spec(tmp_path, point_spec(c_m))  # metres, without "crs"
    code, out, err = run(["deform", spec, src, "-o", tmp_path / "out.las"], capsys)
    assert code == 0 and "0 moved" in out
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "no constraint's region" in lines[0] and "different coordinates" in lines[0]
    assert 'add "crs" to the spec' in lines[0] and "EPSG:2277" in lines[0]
    # a file without CRS: the same warning
    np.save(tmp_path / "p.npy", rng.uniform(0, 1, (100, 3)))
    code, out, err = run(["deform", spec, tmp_path / "p.npy", "-o", tmp_path / "o.npy"], capsys)
    assert code == 0 and "no constraint's region" in err and "give the spec in the file's coordinates" in err
    # a region that meets the points and moves none of them: no warning
    np.save(tmp_path / "q.npy", np.full((10, 3), [c_m[0] + RADIUS * 0.999, c_m[1], c_m[2]]) + [[0, 0, 0]])
    code, out, err = run(["deform", spec, tmp_path / "q.npy", "-o", tmp_path / "o2.npy"], capsys)
    assert code == 0 and err == ""


# -------------------------------------------------------------------------------------- batch


def test_batch_reports_each_files_crs(tmp_path, rng):
    centre = to_projected("EPSG:2277", -97.7, 30.3)
    c_m = [*pyproj.Transformer.from_crs("EPSG:2277", "EPSG:32139", always_xy=True).transform(*centre), 125.0]
    scans = tmp_path / "scans"
    scans.mkdir()
    make_las(scans / "feet.las", "EPSG:2277", tile(rng, centre, FT_US))
    xyz_m = tile(rng, np.array(c_m[:2]), 1.0)
    make_las(scans / "metres.las", "EPSG:32139", xyz_m, version="1.4", point_format=6)
    make_las(scans / "ll.las", "EPSG:4326", lonlat_tile(rng))
    write_ply(scans / "scan.ply", tile(rng, np.array(c_m[:2]), 1.0))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", MetadeformWarning)
        rows = batch.run(point_spec(c_m, "EPSG:32139"), [scans], tmp_path / "out", jobs=1, progress=False)
    by = {r["output"]: r for r in rows}
    assert all(r["status"] == "ok" for r in rows), [r["error"] for r in rows]
    assert by["feet.las"]["crs"].startswith(
        "EPSG:2277 NAD83 / Texas Central (ftUS) from its GeoTIFF keys -> EPSG:32139"
    )
    assert by["metres.las"]["crs"] == "EPSG:32139 NAD83 / Texas Central from its WKT (the spec's)"
    assert by["ll.las"]["crs"].startswith("EPSG:4326 WGS 84 from its GeoTIFF keys -> EPSG:32139")
    assert by["scan.ply"]["crs"] == "EPSG:32139 NAD83 / Texas Central (the spec's; the file records none)"
    assert by["feet.las"]["moved"] > 100 and by["metres.las"]["moved"] > 100
    assert any("scan.ply: records no CRS" in str(w.message) for w in caught)
    line = json.loads((tmp_path / "out" / "report.jsonl").read_text().splitlines()[0])
    assert "crs" in line

    # without "crs" in the spec the lon/lat file fails (its line says why), the others are done
    with pytest.warns(MetadeformWarning, match=r"feet\.las: no constraint's region .* add \"crs\" to the spec"):
        rows = batch.run(point_spec(c_m), [scans], tmp_path / "out2", jobs=1, progress=False)
    by = {r["output"]: r for r in rows}
    assert by["ll.las"]["status"] == "failed" and "longitude/latitude" in by["ll.las"]["error"]
    assert (
        by["metres.las"]["status"] == "ok"
        and by["metres.las"]["crs"] == "EPSG:32139 NAD83 / Texas Central from its WKT"
    )


def test_batch_crs_option(tmp_path, rng, capsys):
    centre = to_projected("EPSG:2277", -97.7, 30.3)
    c_m = [*pyproj.Transformer.from_crs("EPSG:2277", "EPSG:32139", always_xy=True).transform(*centre), 125.0]
    scans = tmp_path / "scans"
    scans.mkdir()
    write_ply(scans / "scan.ply", tile(rng, centre, FT_US))
    spec = write_spec(tmp_path, point_spec(c_m, "EPSG:32139"))
    args = ["batch", spec, scans, "-o", tmp_path / "out", "--crs", "EPSG:2277", "-q", "--jobs", "1"]
    code, _out, err = run(args, capsys)
    assert code == 0, err
    row = json.loads((tmp_path / "out" / "report.jsonl").read_text())
    assert (
        row["crs"].startswith("EPSG:2277 NAD83 / Texas Central (ftUS) from --crs -> EPSG:32139") and row["moved"] > 100
    )
    code, _, err = run(["batch", spec, scans, "-o", tmp_path / "out3", "--crs", "EPSG:nope"], capsys)
    assert code == 2 and err.startswith("metadeform: error: --crs:") and not (tmp_path / "out3").exists()


# ------------------------------------------------------------------------------ spec and API


@pytest.mark.parametrize(
    "value, words",
    [
        ("EPSG:999999", "not a CRS pyproj understands"),
        ("EPSG:4326", "geographic (degrees)"),
        (3.5, "expected a CRS"),
        (True, "expected a CRS"),
        ("EPSG:5703", "vertical only"),
    ],
)
def test_spec_crs_errors(value, words, tmp_path, capsys):
    spec = write_spec(tmp_path, point_spec([0, 0, 0], value))
    code, _, err = run(["validate", spec], capsys)
    assert code == 2 and err.startswith("metadeform: error: crs: ") and words in err
    assert len(err.strip().splitlines()) == 1


def test_spec_crs_in_schema():
    import jsonschema

    from metadeform.spec import schema

    v = jsonschema.Draft202012Validator(schema())
    assert not list(v.iter_errors(point_spec([0, 0, 0], "EPSG:32615")))
    assert not list(v.iter_errors(point_spec([0, 0, 0], 32615)))
    assert list(v.iter_errors(point_spec([0, 0, 0], [1])))


def test_transform_api():
    fc = parse_crs("EPSG:2277", "--crs", "--crs")
    t = transform(fc, "EPSG:32139")
    assert not t.identity and t.spec.code == "EPSG:32139"
    p = np.array([[3.1275e6, 1.00827e7, 400.0], [3.128e6, 1.0083e7, 410.0]])
    q = t.to_spec(p)
    np.testing.assert_allclose(q[:, 2], p[:, 2] * FT_US, rtol=1e-15)
    np.testing.assert_allclose(t.to_file(q), p, atol=1e-6)
    np.testing.assert_allclose(t.jacobian(p), np.broadcast_to(np.eye(3) * FT_US, (2, 3, 3)), rtol=1e-6, atol=1e-9)
    assert transform(fc, "EPSG:2277").identity
    with pytest.raises(InputError, match="geocentric"):
        transform(fc, "EPSG:4978")
    with pytest.raises(SpecError, match="--crs"):
        parse_crs("nope", "--crs", "--crs")


def test_coordinates_without_any_crs(tmp_path):
    np.save(tmp_path / "p.npy", np.zeros((3, 3)))
    way = coordinates(tmp_path / "p.npy")
    assert way.transform is None and way.report is None and way.file is None


def test_unreadable_crs_record(tmp_path, rng, capsys):
    from laspy.vlrs.known import WktCoordinateSystemVlr

    h = laspy.LasHeader(version="1.4", point_format=6)
    h.scales, h.offsets = [SCALE] * 3, [0.0, 0.0, 0.0]
    h.vlrs.append(WktCoordinateSystemVlr('PROJCS["not a CRS"'))
    h.global_encoding.wkt = True
    las = laspy.LasData(h)
    xyz = tile(rng, (1000.0, 2000.0), 1.0)
    las.x, las.y, las.z = xyz.T
    las.write(str(tmp_path / "w.las"))
    # without "crs": deformed in its own coordinates, said in one line
    spec = write_spec(tmp_path, point_spec([1000.0, 2000.0, 125.0]))
    code, out, err = run(["deform", spec, tmp_path / "w.las", "-o", tmp_path / "o.las"], capsys)
    assert code == 0 and len(err.strip().splitlines()) == 1
    assert "its CRS record is not a CRS pyproj understands" in err and "own coordinates" in err
    assert " 0 moved" not in out
    # with "crs": refused (nothing to transform from), unless --crs says what the coordinates are
    spec = write_spec(tmp_path, point_spec([1000.0, 2000.0, 125.0], "EPSG:32139"), "crs.json")
    code, _, err = run(["deform", spec, tmp_path / "w.las", "-o", tmp_path / "o2.las"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "pass --crs" in err
    assert not (tmp_path / "o2.las").exists()
    code, _, err = run(["deform", spec, tmp_path / "w.las", "-o", tmp_path / "o2.las", "--crs", "EPSG:32139"], capsys)
    assert code == 0 and err == ""


def test_corrupt_las_is_the_readers_one_line(tmp_path, rng, capsys):
    src = make_las(tmp_path / "a.las", "EPSG:2277", tile(rng, (3.1e6, 1.008e7), FT_US))
    (tmp_path / "cut.las").write_bytes(src.read_bytes()[:150])
    spec = write_spec(tmp_path, point_spec([0.0, 0.0, 0.0], "EPSG:32139"))
    code, _, err = run(["deform", spec, tmp_path / "cut.las", "-o", tmp_path / "o.las"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "truncated" in err


@pytest.mark.parametrize(
    "src, dst, lonlat, exact",
    [
        ("EPSG:2277", "EPSG:32139", (-97.7, 30.3), False),  # a change of units: affine over a tile
        ("EPSG:2994", "EPSG:2993", (-122.6, 45.5), False),  # another projection: affine to 1e-9 m
        ("EPSG:4326", "EPSG:32615", (-93.0, 45.0), True),  # degrees: pyproj for every point
    ],
)
def test_transform_equals_pyprojs(src, dst, lonlat, exact, rng):
    fc = parse_crs(src, "--crs", "--crs")
    t = transform(fc, dst)
    centre = np.array(lonlat) if fc.geographic else to_projected(src, *lonlat)
    half = 0.01 if fc.geographic else 2000.0
    p = np.column_stack([rng.uniform(-half, half, (20000, 2)) + centre, rng.uniform(0, 100, 20000)])
    tr = pyproj.Transformer.from_crs(src, dst, always_xy=True)
    want = np.column_stack([*tr.transform(p[:, 0], p[:, 1]), p[:, 2] * fc.factors[2] / t.spec.factors[2]])
    got = t.to_spec(p)
    if exact:
        np.testing.assert_array_equal(got, want)
    else:  # the affine map: within the rounding of pyproj's own arithmetic
        assert np.abs(got - want).max() <= 1e-8
    back = t.to_file(got)
    assert np.abs(back - p).max() <= (1e-12 if fc.geographic else 1e-7)


def test_only_points_near_the_regions_are_transformed_and_nothing_changes(tmp_path, rng):
    centre = to_projected("EPSG:2277", -97.7, 30.3)
    src = make_las(tmp_path / "in.las", "EPSG:2277", tile(rng, centre, FT_US, n=20000))
    tr = pyproj.Transformer.from_crs("EPSG:2277", "EPSG:32139", always_xy=True)
    c_m = np.array([*tr.transform(*centre), 125.0])
    spec = point_spec(c_m + [250.0, 0.0, 0.0], "EPSG:32139")
    spec["constraints"].append(
        dict(spec["constraints"][0], center=(c_m - [0.0, 300.0, 0.0]).tolist(), radius=80.0, plateau=40.0)
    )
    # with check, every point is transformed (det J everywhere); without, those near a region
    a = deform_file(spec, src, tmp_path / "a.las", chunk=3000)
    b = deform_file(spec, src, tmp_path / "b.las", chunk=3000, check=True)
    assert (tmp_path / "a.las").read_bytes() == (tmp_path / "b.las").read_bytes()
    assert a.moved == b.moved > 100 and b.min_det is not None and 0 < b.min_det < 1
