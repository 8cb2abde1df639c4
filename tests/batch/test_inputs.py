"""metadeform.batch.inputs: files, folders (-r), glob patterns and URLs; outputs mirroring them."""

from __future__ import annotations

import os

import pytest

from metadeform.batch import expand
from metadeform.batch.inputs import NOT_POINTS
from metadeform.errors import InputError


def rels(items):
    return [it.rel for it in items]


def test_folder_top_level_and_recursive(scans, tmp_path):
    out = tmp_path / "out"
    assert rels(expand([scans], out)) == ["a.npy", "t0.ply", "t1.ply", "t2.ply", "t3.ply"]
    items = expand([scans], out, recursive=True)
    assert rels(items) == ["a.npy", "sub/b.xyz", "t0.ply", "t1.ply", "t2.ply", "t3.ply"]
    it = items[1]
    assert it.source == os.path.join(str(scans), "sub", "b.xyz")
    assert it.path == os.path.abspath(it.source) and it.output == os.path.join(str(out), "sub", "b.xyz")


def test_folder_leaves_out_hidden_unreadable_and_outdir(scans, tmp_path):
    (scans / ".hidden.ply").write_bytes(b"x")
    (scans / "notes.md").write_text("not a scan")
    (scans / ".cache").mkdir()
    (scans / ".cache" / "c.ply").write_bytes(b"x")
    out = scans / "out"  # OUTDIR inside the input folder: its files are never inputs
    out.mkdir()
    (out / "t0.ply").write_bytes(b"an earlier output")
    got = rels(expand([scans], out, recursive=True))
    assert got == ["a.npy", "sub/b.xyz", "t0.ply", "t1.ply", "t2.ply", "t3.ply"]


def test_glob_patterns_keep_paths_below_their_fixed_part(scans, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    items = expand(["scans/**/*.xyz", "scans/t[01].ply"], "out")
    assert rels(items) == ["sub/b.xyz", "t0.ply", "t1.ply"]
    assert [it.source for it in items] == [os.path.join("scans", "sub", "b.xyz"), "scans/t0.ply", "scans/t1.ply"]
    assert rels(expand(["*/t3.ply"], "out")) == ["scans/t3.ply"]
    # a matched folder is expanded like a folder
    assert rels(expand(["scan?"], "out")) == [
        "scans/a.npy",
        "scans/t0.ply",
        "scans/t1.ply",
        "scans/t2.ply",
        "scans/t3.ply",
    ]


def test_explicit_file_is_taken_whatever_its_extension(scans, tmp_path):
    odd = scans / "odd.foo"
    odd.write_text("?")
    items = expand([odd, scans / "t1.ply"], tmp_path / "out")
    assert rels(items) == ["odd.foo", "t1.ply"]


def test_duplicates_are_taken_once(scans, tmp_path):
    items = expand([scans / "t1.ply", scans, str(scans / "t1.ply")], tmp_path / "out")
    assert rels(items) == ["t1.ply", "a.npy", "t0.ply", "t2.ply", "t3.ply"]


def test_format_replaces_every_extension(scans, tmp_path):
    items = expand([scans], tmp_path / "out", recursive=True, format=".LAS")
    assert rels(items) == ["a.las", "sub/b.las", "t0.las", "t1.las", "t2.las", "t3.las"]
    assert rels(expand([scans / "t0.ply"], tmp_path / "out", format="npy")) == ["t0.npy"]


@pytest.mark.parametrize("fmt", ["foo", "", ".", 3])
def test_bad_format(scans, tmp_path, fmt):
    with pytest.raises(InputError, match="format"):
        expand([scans], tmp_path / "out", format=fmt)


def test_errors_before_anything(scans, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(InputError, match=r"^nothing\.ply: no such file or folder$"):
        expand(["nothing.ply"], "out")
    with pytest.raises(InputError, match=r"scans/\*\.las: matches no file"):
        expand(["scans/*.las"], "out")
    (tmp_path / "empty" / "deeper").mkdir(parents=True)
    with pytest.raises(InputError, match=r"empty: no file that metadeform reads in this folder \(use -r"):
        expand(["empty"], "out")
    with pytest.raises(InputError, match="no input"):
        expand([], "out")
    assert not (tmp_path / "out").exists()


def test_two_inputs_with_one_output(scans, tmp_path):
    other = tmp_path / "other"
    other.mkdir()
    (other / "t0.ply").write_bytes((scans / "t0.ply").read_bytes())
    with pytest.raises(InputError, match=r"t0\.ply and .*t0\.ply: both would be written to .*out/t0\.ply"):
        expand([scans, other], tmp_path / "out")
    (other / "a.ply").write_bytes((scans / "t0.ply").read_bytes())
    with pytest.raises(InputError, match=r"a\.npy and .*a\.ply: both would be written to .*out/a\.las"):
        expand([scans / "a.npy", other / "a.ply"], tmp_path / "out", format="las")


def test_an_output_is_never_its_input(scans):
    with pytest.raises(InputError, match=r"t0\.ply: its output .* is the file itself; choose another OUTDIR"):
        expand([scans / "t0.ply"], scans)


def test_urls_are_listed_through_fsspec(scans, tmp_path):
    pytest.importorskip("fsspec")
    url = "file://" + str(scans)
    items = expand([url], tmp_path / "out", recursive=True)
    assert rels(items) == ["a.npy", "sub/b.xyz", "t0.ply", "t1.ply", "t2.ply", "t3.ply"]
    assert all(it.path.startswith("file://") and it.path == it.source for it in items)
    assert rels(expand([url + "/t*.ply"], "memory://out")) == ["t0.ply", "t1.ply", "t2.ply", "t3.ply"]
    assert expand([url + "/t*.ply"], "memory://out")[0].output == "memory://out/t0.ply"
    with pytest.raises(InputError, match="no such file or folder"):
        expand([url + "/nothing.ply"], tmp_path / "out")


def test_a_folder_inside_outdir_is_refused(scans):
    with pytest.raises(InputError, match=r"scans: is OUTDIR or inside it; choose another OUTDIR"):
        expand([scans], scans)
    with pytest.raises(InputError, match="is OUTDIR or inside it"):
        expand([scans / "sub"], scans)


# -- point clouds by their content ------------------------------------------------------------------

README = "Survey of the north site, March 2021.\nThree stations; see notes.txt for the targets.\n"
NOTES = "# targets\n1 2 3 were set on the wall\n4 5 6\n"


def test_text_that_is_not_point_columns_is_skipped(scans, tmp_path):
    (scans / "README.txt").write_text(README)
    (scans / "notes.txt").write_text(NOTES)
    (scans / "pdal.csv").write_text('"X","Y","Z","Intensity"\n1.000,2.000,3.000,7.000\n')
    (scans / "declared.txt").write_text("# columns: x y z\n")
    items = expand([scans], tmp_path / "out", recursive=True)
    skips = {it.rel: it.skip for it in items}
    assert skips["README.txt"] == NOT_POINTS and skips["notes.txt"] == NOT_POINTS
    assert NOT_POINTS.startswith("not a point cloud")
    assert {k for k, v in skips.items() if v is None} == {
        "a.npy",
        "sub/b.xyz",
        "t0.ply",
        "t1.ply",
        "t2.ply",
        "t3.ply",
        "pdal.csv",
        "declared.txt",
    }
    # named explicitly: the same test; with --columns every text file is taken
    assert expand([scans / "README.txt"], tmp_path / "out")[0].skip == NOT_POINTS
    assert all(it.skip is None for it in expand([scans], tmp_path / "out", columns="x,y,z"))


def test_batch_reports_skipped_files_and_leaves_them_alone(scans, tmp_path, capsys):
    from batch_files import POINT_SPEC, cli, report_rows, write_spec

    from metadeform import batch

    (scans / "README.txt").write_text(README)
    (scans / "notes.txt").write_text(NOTES)
    spec = write_spec(tmp_path, POINT_SPEC)
    out = tmp_path / "out"
    rows = batch.run(spec, [scans], out, jobs=1, progress=False)
    by = {r["output"]: r for r in rows}
    for name in ("README.txt", "notes.txt"):
        r = by[name]
        assert r["status"] == "skipped" and r["error"] == f"{scans / name}: {NOT_POINTS}"
        assert r["points"] is None and r["output_sha256"] is None and not (out / name).exists()
    assert {r["status"] for n, r in by.items() if n not in ("README.txt", "notes.txt")} == {"ok"}
    assert report_rows(out) == rows
    # the CLI: exit 0, the summary names them
    res = cli("batch", str(spec), str(scans), "-o", str(tmp_path / "out2"))
    assert res.returncode == 0, res.stderr
    assert f"skipped: {scans / 'README.txt'}: not a point cloud" in res.stdout
    assert f"skipped: {scans / 'notes.txt'}: not a point cloud" in res.stdout


# -- only regular files; loops of symbolic links --------------------------------------------------


@pytest.mark.parametrize("kind", ["fifo", "socket", "device"])
def test_files_that_are_not_regular_are_skipped_never_opened(scans, tmp_path, monkeypatch, kind):
    from special_files import NAMES, needs_posix, no_hang, special

    if needs_posix.args[0]:
        pytest.skip("POSIX special files")
    why = f"is {NAMES[kind]}, not a regular file"
    out = tmp_path / "out"
    monkeypatch.chdir(tmp_path)
    with (
        special(kind, scans, "odd.xyz") as top,
        special(kind, scans / "sub", "deep.ply", "/dev/null") as deep,
        no_hang(),
    ):
        assert {it.rel: it.skip for it in expand([scans], out)}["odd.xyz"] == why
        found = {it.rel: it.skip for it in expand([scans], out, recursive=True)}
        assert found["odd.xyz"] == why and found["sub/deep.ply"] == why
        assert {k for k, v in found.items() if v is None} == {
            "a.npy",
            "sub/b.xyz",
            "t0.ply",
            "t1.ply",
            "t2.ply",
            "t3.ply",
        }
        assert {it.rel: it.skip for it in expand(["scans/**/*.ply"], out)}["sub/deep.ply"] == why
        (named,) = expand([top], out)  # named explicitly: the same
        assert named.skip == why and named.source == top
        assert expand([deep], out)[0].skip == why


def test_a_batch_reports_a_fifo_as_skipped_and_goes_on(scans, tmp_path, capsys):
    from batch_files import POINT_SPEC, report_rows
    from special_files import needs_posix, no_hang, special

    from metadeform import batch

    if needs_posix.args[0]:
        pytest.skip("POSIX special files")
    out = tmp_path / "out"
    with special("fifo", scans / "sub", "pipe.ply") as fifo, no_hang(60):
        rows = batch.run(POINT_SPEC, [scans], out, jobs=1, recursive=True)
    by = {r["output"]: r for r in rows}
    r = by["sub/pipe.ply"]
    assert r["status"] == "skipped" and r["error"] == f"{fifo}: is a FIFO, not a regular file"
    assert r["input_sha256"] is None and not (out / "sub" / "pipe.ply").exists()
    assert {x["status"] for k, x in by.items() if k != "sub/pipe.ply"} == {"ok"} and report_rows(out) == rows
    assert f"skipped: {fifo}: is a FIFO, not a regular file" in capsys.readouterr().out


def test_loops_of_symbolic_links_end_and_each_folder_is_taken_once(scans, tmp_path, monkeypatch, rng):
    from batch_files import write_npy
    from special_files import no_hang

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    write_npy(elsewhere / "e.npy", 10, rng)
    os.symlink(".", scans / "self")  # loops: to the folder itself and to its parent
    os.symlink("..", scans / "sub" / "up")
    os.symlink("../../scans", scans / "sub" / "again")
    os.symlink(elsewhere, scans / "linked")  # a link to a folder outside: followed, once
    os.symlink(elsewhere, scans / "sub" / "linked2")
    out = tmp_path / "out"
    monkeypatch.chdir(tmp_path)
    with no_hang():
        got = rels(expand([scans], out, recursive=True))
        assert got == ["a.npy", "linked/e.npy", "sub/b.xyz", "t0.ply", "t1.ply", "t2.ply", "t3.ply"]
        assert rels(expand(["scans/**/*.npy"], out)) == ["a.npy", "linked/e.npy"]
        assert sorted(rels(expand(["scans/**"], out))) == got
        # one level of wildcards follows a link as glob.glob does (no loop to end there)
        assert rels(expand(["scans/*/*.npy"], out)) == ["linked/e.npy", "self/a.npy"]


def test_a_tree_of_many_loops_is_walked_in_linear_time(tmp_path, monkeypatch):
    """Two links back to the root in every folder of a 12-deep chain: glob.glob's ``**`` follows
    every path (4096 and more); the walk visits each folder once."""
    from special_files import no_hang

    d = tmp_path / "tree"
    d.mkdir()
    cur = d
    for i in range(12):
        os.symlink(d, cur / "back1")
        os.symlink(d, cur / "back2")
        (cur / f"f{i}.npy").write_bytes(b"x")
        cur = cur / f"level{i}"
        cur.mkdir()
    monkeypatch.chdir(tmp_path)
    with no_hang(30):
        assert len(expand(["tree/**/*.npy"], tmp_path / "out")) == 12
        assert len(expand(["tree"], tmp_path / "out", recursive=True)) == 12
