"""The editor bench section: registered, and its rows (an edit to the positions queued and
received, against the deformer call) on a small terrain."""

import pytest

from metadeform.bench import SECTIONS


def test_section_is_registered():
    assert "edit" in SECTIONS


def test_rows():
    pytest.importorskip("viser")
    from metadeform.bench import edit

    rows = edit.rows([70_000], repeat=1)
    assert [(r["case"], r["method"]) for r in rows] == [
        (case, method)
        for case, _ in edit.CASES
        for method in ("deformer call", "edit -> positions queued", "edit -> positions received (websocket client)")
    ]
    assert all(r["points"] == 70_000 and r["ms"] > 0 for r in rows) and rows[0]["ratio"] == 1.0
    assert 0 < rows[0]["moved"] < rows[3]["moved"] <= 70_000 and 1 <= rows[0]["blocks sent"] <= 2
