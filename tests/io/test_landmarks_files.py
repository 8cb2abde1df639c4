"""Landmarks from the tools people pick them with: MeshLab PickPoints (.pp), CSV with named columns
in any order and any separator, pairs by name, and the writers the editor calls."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from metadeform.errors import FormatError, InputError
from metadeform.io.landmarks import Landmarks, load_landmarks, read_points, write_landmarks, write_points
from metadeform.io.pickpoints import read_pp, write_pp

MESHLAB_PP = """<!DOCTYPE PickedPoints>
<PickedPoints>
 <DocumentData>
  <DateTime time="16:00:00" date="2024-01-01"/>
  <User name="surveyor"/>
  <DataFileName name="scan.ply"/>
  <templateName name=""/>
 </DocumentData>
 <point x="1.5" y="-2" z="3.25" name="GCP1" active="1"/>
 <point x="0" y="0" z="0" name="GCP2" active="0"/>
 <point x="4" y="5" z="6e-1" name="GCP3" active="1"/>
</PickedPoints>
"""


def test_meshlab_file_reads_with_names_and_active_flags(tmp_path):
    p = tmp_path / "a.pp"
    p.write_text(MESHLAB_PP)
    pp = read_pp(p)
    assert pp.names == ("GCP1", "GCP2", "GCP3")
    np.testing.assert_array_equal(pp.points, [[1.5, -2, 3.25], [0, 0, 0], [4, 5, 0.6]])
    np.testing.assert_array_equal(pp.active, [True, False, True])
    names, pts = read_points(p)  # the inactive point left out
    assert names == ("GCP1", "GCP3")
    np.testing.assert_array_equal(pts, [[1.5, -2, 3.25], [4, 5, 0.6]])


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("<PickedPoints><point x='1' y='2'/></PickedPoints>", r"<point> \(line 1\): no z attribute"),
        ("<PickedPoints><point x='1' y='2' z='nan' name='a'/></PickedPoints>", r"<point name='a'> \(line 1\): z must"),
        ("<PickedPoints><point x='1' y='2' z='q' name='a'/></PickedPoints>", r"z must be a finite number, got 'q'"),
        ("<PickedPoints>\n<point x='1' y='2' z='3'", r"not well-formed XML at line 2 column"),
        ("<Other/>", r"<Other> \(line 1\): expected the root element <PickedPoints>"),
        ("<PickedPoints></PickedPoints>", r"no <point> elements"),
        ("<PickedPoints><point x='1' y='2' z='3' active='yes'/></PickedPoints>", r"active must be 0 or 1"),
        (
            "<PickedPoints>\n<point x='1' y='2' z='3' name='a'/>\n<point x='1' y='2' z='4' name='a'/></PickedPoints>",
            r"<point name='a'> \(line 3\): the same name as the point of line 2",
        ),
        (
            '<!DOCTYPE p [<!ENTITY a "aaaa">]><PickedPoints><point x="&a;" y="1" z="1"/></PickedPoints>',
            r"internal subsets and external DTDs are not read",
        ),
        (
            '<!DOCTYPE p SYSTEM "http://x/p.dtd"><PickedPoints/>',
            r"internal subsets and external DTDs are not read",
        ),
    ],
)
def test_malformed_files_are_one_line_naming_file_and_element(tmp_path, text, message):
    p = tmp_path / "bad.pp"
    p.write_text(text)
    with pytest.raises(FormatError, match=message) as info:
        read_pp(p)
    assert str(info.value).startswith(f"{p}: ") and "\n" not in str(info.value)


def test_billion_laughs_is_refused_before_expansion(tmp_path):
    ents = '<!ENTITY a0 "lol">' + "".join(f'<!ENTITY a{i} "&a{i - 1};&a{i - 1};&a{i - 1};">' for i in range(1, 10))
    p = tmp_path / "bomb.pp"
    p.write_text(f"<!DOCTYPE PickedPoints [{ents}]><PickedPoints><point x='1' y='1' z='1' name='&a9;'/></PickedPoints>")
    with pytest.raises(FormatError, match="not read"):
        read_pp(p)


@pytest.mark.parametrize(
    "text",
    [
        "name,sx,sy,sz,tx,ty,tz\nA,0,0,0,1,2,3\nB,1,1,1,2,3,4\n",
        "tz;ty;tx;name;sz;sy;sx\n3;2;1;A;0;0;0\n4;3;2;B;1;1;1\n",
        "# whitespace\nx y z tx ty tz name\n0 0 0 1 2 3 A\n1 1 1 2 3 4 B\n",
        '"name","x","y","z","tx","ty","tz","note"\n"A",0,0,0,1,2,3,x\nB,1,1,1,2,3,4,y\n',
    ],
)
def test_csv_named_columns_in_any_order_and_separator(tmp_path, text):
    p = tmp_path / "lm.csv"
    p.write_text(text)
    lm = load_landmarks(p)
    assert lm.names == ("A", "B")
    np.testing.assert_array_equal(lm.source, [[0, 0, 0], [1, 1, 1]])
    np.testing.assert_array_equal(lm.target, [[1, 2, 3], [2, 3, 4]])


def test_two_point_files_pair_by_name_in_any_order(tmp_path):
    (tmp_path / "s.pp").write_text(MESHLAB_PP)
    (tmp_path / "t.csv").write_text("z,name,x,y\n9,GCP3,7,8\n1,GCP1,2,3\n")
    lm = load_landmarks(tmp_path / "s.pp", tmp_path / "t.csv")
    assert lm.names == ("GCP1", "GCP3")
    np.testing.assert_array_equal(lm.target, [[2, 3, 1], [7, 8, 9]])


def test_names_on_one_side_only_are_listed(tmp_path):
    (tmp_path / "s.pp").write_text(MESHLAB_PP)
    (tmp_path / "t.csv").write_text("name,x,y,z\nGCP1,2,3,1\nGCP7,7,8,9\nGCP2,0,0,0\n")
    with pytest.raises(FormatError) as info:
        load_landmarks(tmp_path / "s.pp", tmp_path / "t.csv")
    msg = str(info.value)
    assert "'GCP3' only in" in msg and "s.pp" in msg and "'GCP7', 'GCP2' only in" in msg and "t.csv" in msg


def test_csv_errors(tmp_path):
    p = tmp_path / "d.csv"
    p.write_text("name,x,y,z,tx,ty,tz\nA,0,0,0,1,1,1\nA,1,1,1,2,2,2\n")
    with pytest.raises(FormatError, match=r"d\.csv: row 3: the name 'A' is given twice \(first at row 2\)"):
        load_landmarks(p)
    p.write_text("name,x,y,z\nA,0,0,0\n")
    with pytest.raises(FormatError, match=r"missing tx, ty, tz"):
        load_landmarks(p)
    p.write_text("name,x,x,z,tx,ty,tz\n")
    with pytest.raises(FormatError, match=r"the column 'x' is named twice"):
        load_landmarks(p)
    with pytest.raises(FormatError, match=r"a PickPoints file holds one side"):
        load_landmarks(tmp_path / "one.pp")


finite = st.floats(-1e9, 1e9, allow_nan=False, allow_infinity=False)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(finite, finite, finite, finite, finite, finite), min_size=1, max_size=8))
def test_writers_round_trip_bit_for_bit(tmp_path_factory, rows):
    d = tmp_path_factory.mktemp("rt")
    a = np.array(rows, dtype=np.float64)
    names = tuple(f"P {k}" for k in range(len(a)))
    lm = Landmarks(names, a[:, :3], a[:, 3:])
    for ext in (".csv", ".json"):
        back = load_landmarks(write_landmarks(d / f"lm{ext}", lm))
        assert back.names == names
        np.testing.assert_array_equal(back.source, lm.source)
        np.testing.assert_array_equal(back.target, lm.target)
    for ext in (".pp", ".csv"):
        got_names, got = read_points(write_points(d / f"side{ext}", names, a[:, :3]))
        assert got_names == names
        np.testing.assert_array_equal(got, a[:, :3])


def test_pp_writer_keeps_inactive_points_and_escapes_names(tmp_path):
    names = ['a "quoted" <name> & more', "b"]
    write_pp(tmp_path / "x.pp", names, [[0, 0, 0], [1, 2, 3]], active=[False, True], data_file="scan.ply")
    pp = read_pp(tmp_path / "x.pp")
    assert pp.names == tuple(names)
    np.testing.assert_array_equal(pp.active, [False, True])
    with pytest.raises(InputError, match=r"names: 'a' is given twice"):
        write_points(tmp_path / "y.pp", ["a", "a"], [[0, 0, 0], [1, 1, 1]])
    with pytest.raises(InputError, match=r"cannot be written to a CSV"):
        write_points(tmp_path / "y.csv", ["a,b"], [[0, 0, 0]])
    with pytest.raises(InputError, match=r"not \.txt"):
        write_landmarks(tmp_path / "y.txt", Landmarks(("a",), np.zeros((1, 3)), np.ones((1, 3))))
