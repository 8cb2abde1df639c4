"""The batch engine's bookkeeping, with a runner that needs no processes: a signal that arrives
while finished tasks are being applied must not lose their report lines."""

from concurrent.futures import Future
from concurrent.futures.process import BrokenProcessPool

import pytest

from metadeform.batch.engine import Engine
from metadeform.batch.inputs import Item
from metadeform.batch.local import Outcome
from metadeform.batch.progress import Display
from metadeform.batch.report import Report, new_row


class _Runner:
    """Runs every task at once; ``wait`` hands all finished ones over in one batch."""

    window = 8
    where = "here"

    def __init__(self):
        self.finished: list[Future] = []
        self.abandoned = False

    def submit(self, kind, task):
        f = Future()
        row = new_row(task.source, task.rel, "s")
        row.update(status="ok", points=1, moved=1, nonfinite=0)
        f.set_result(row)
        self.finished.append(f)
        return f

    def _outcome(self, f):
        return Outcome(f, f.result(), None)

    def wait(self, timeout):
        out, self.finished = [self._outcome(f) for f in self.finished], []
        return out

    def abandon(self):
        self.abandoned = True
        return []

    def outcome(self, handle):
        return self._outcome(handle) if handle.done() else None

    def close(self):
        pass


class _SignalOnSecondEnd(Display):
    """Raises KeyboardInterrupt (as the CLI's signal handler would) when the second file ends."""

    def __init__(self):
        self.ended = 0

    def end(self, index, row):
        self.ended += 1
        if self.ended == 2:
            raise KeyboardInterrupt


def test_a_signal_while_applying_finished_tasks_loses_no_report_line(tmp_path):
    items = [Item(f"in{i}.ply", f"/in{i}.ply", f"in{i}.ply", str(tmp_path / f"in{i}.ply")) for i in range(4)]
    runner = _Runner()
    report = Report(str(tmp_path / "report.jsonl"), len(items))
    engine = Engine(items, runner, report, _SignalOnSecondEnd(), "s")
    with pytest.raises(KeyboardInterrupt):
        engine.run(range(4))
    assert runner.abandoned and engine.interrupted
    # All four tasks had finished: the two applied before the signal, the one it cut short and the
    # one not yet looked at all have their line.
    assert [r["output"] for r in report.rows if r is not None] == [f"in{i}.ply" for i in range(4)]
    assert all(r["status"] == "ok" for r in report.rows if r is not None)
    assert engine.in_flight == {}


class _LosingRunner(_Runner):
    """Task 1's first submission is lost with its worker; task 2 ran three times on the cluster
    (its scheduler ran it again twice, as Dask does after a worker dies)."""

    def __init__(self):
        super().__init__()
        self.submitted = []

    def submit(self, kind, task):
        self.submitted.append(task.index)
        f = super().submit(kind, task)
        if task.index == 1 and self.submitted.count(1) == 1:
            f = Future()
            f.set_exception(BrokenProcessPool("a worker died"))
            self.finished[-1] = f
        return f

    def _outcome(self, f):
        if f.exception() is not None:
            return Outcome(f, None, f.exception(), lost=True)
        return Outcome(f, f.result(), None, attempts=3 if f.result()["output"] == "in2.ply" else 1)


def test_attempts_count_every_run_of_a_file(tmp_path):
    items = [Item(f"in{i}.ply", f"/in{i}.ply", f"in{i}.ply", str(tmp_path / f"in{i}.ply")) for i in range(3)]
    runner = _LosingRunner()
    report = Report(str(tmp_path / "report.jsonl"), len(items))
    Engine(items, runner, report, Display(), "s").run(range(3))
    assert sorted(runner.submitted) == [0, 1, 1, 2]
    assert [(r["status"], r["attempts"]) for r in report.rows] == [("ok", 1), ("ok", 2), ("ok", 3)]
