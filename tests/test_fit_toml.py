"""Specs written as TOML (metadeform.specfile; fit -o fit.toml, solve -o x.toml) read back to the same spec."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import metadeform as md
from metadeform.cli import main
from metadeform.errors import InputError
from metadeform.spec import load_spec
from metadeform.specfile import to_toml, write_spec

pytest.importorskip("tomli_w")

README_SPEC = {
    "description": "every kind",
    "constraints": [
        {"kind": "point", "center": [0, 0, 0], "radius": 1.0, "offset": [0, 0, 0.3], "metric": "chebyshev"},
        {"kind": "point", "center": [0, 0, 0], "radii": [1, 0.5, 2], "offset": [0, 0, 0.3]},
        {"kind": "segment", "start": [0, 0, 0], "end": [1, 0, 0], "radius": 0.5, "offset": [0, 0, 0.2]},
        {"kind": "polyline", "points": [[0, 0, 0], [1, 0, 0], [1, 1, 0]], "radius": 0.5, "offset": [0, 0, 0.2]},
        {"kind": "bezier", "control_points": [[0, 0, 0], [1, 2, 0], [2, 0, 0]], "radius": 0.5, "offset": [0, 0, 0.2],
         "potential": {"bezier": [1, 1, 0.5, 0, 0]}, "plateau": 0.1},
        {"kind": "polygon", "vertices": [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], "radius": 0.5,
         "offset": [0, 0, 0.2]},
        {"kind": "sphere", "center": [0, 0, 0], "sphere_radius": 0.2, "radius": 0.5, "offset": [0, 0, 0.2]},
        {"kind": "box", "center": [0, 0, 0], "half_extents": [1, 0.5, 0.2], "radius": 0.5, "offset": [0, 0, 0.2]},
    ],
}  # fmt: skip


def test_every_kind_round_trips_through_toml(tmp_path):
    full = md.Deformer.from_spec(README_SPEC).to_spec()  # defaults filled in
    path = write_spec(full, tmp_path / "s.toml")
    assert "[[constraints]]" in (tmp_path / "s.toml").read_text()
    assert load_spec(path) == json.loads(json.dumps(full))


finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(finite, finite, finite, st.floats(1e-3, 1e3), finite), min_size=1, max_size=5))
def test_point_specs_round_trip_bit_for_bit(tmp_path_factory, rows):
    spec = {
        "constraints": [
            {"kind": "point", "center": [x, y, z], "radius": r, "offset": [0.0, 0.0, dz]} for x, y, z, r, dz in rows
        ]
    }
    d = tmp_path_factory.mktemp("t")
    assert load_spec(write_spec(spec, d / "p.toml")) == spec


def test_toml_cannot_hold_nulls_in_arrays_nor_other_extensions(tmp_path):
    with pytest.raises(InputError, match=r"constraints\[0\]\.center\[1\]: null, which TOML cannot hold"):
        to_toml({"constraints": [{"center": [0, None, 0]}]})
    assert "kind" in to_toml({"constraints": [{"kind": "point", "transform": None}]})  # None keys dropped
    with pytest.raises(InputError, match=r"specs are written as \.json or \.toml, not \.yaml"):
        write_spec({}, tmp_path / "s.yaml")


def test_cli_fit_and_solve_write_toml(tmp_path, capsys, rng):
    src = rng.uniform(0, 1, (8, 3))
    dst = src + rng.normal(0, 0.03, (8, 3))
    rows = np.hstack([src, dst]).tolist()
    (tmp_path / "lm.csv").write_text("sx,sy,sz,tx,ty,tz\n" + "".join(",".join(map(repr, r)) + "\n" for r in rows))
    assert main(["fit", str(tmp_path / "lm.csv"), "-o", str(tmp_path / "fit.toml")]) == 0
    assert main(["fit", str(tmp_path / "lm.csv"), "-o", str(tmp_path / "fit.json")]) == 0
    text = (tmp_path / "fit.toml").read_text()
    assert not text.lstrip().startswith("{")  # TOML, not JSON in a .toml file
    assert load_spec(tmp_path / "fit.toml") == load_spec(tmp_path / "fit.json")
    np.testing.assert_allclose(md.Deformer.from_spec(tmp_path / "fit.toml")(src), dst, atol=1e-9)
    spec = {"solve": "exact", "constraints": [{"kind": "point", "center": [0, 0, 0], "radius": 1, "offset": [0, 0, 1]}]}
    (tmp_path / "s.json").write_text(json.dumps(spec))
    assert main(["solve", str(tmp_path / "s.json"), "-o", str(tmp_path / "solved.toml")]) == 0
    assert load_spec(tmp_path / "solved.toml")["constraints"][0]["offset"] == [0, 0, 1]
    capsys.readouterr()
