"""Run one task of a batch by its kind: a whole file (:func:`metadeform.batch.tasks.process_file`),
one piece of a split file or the finishing of its output (:mod:`metadeform.batch.split`). The
one entry point of the local pool's workers and of Dask's."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from . import split, tasks
from .tasks import Context

#: The task kinds and what runs each.
TASKS: dict[str, Callable[..., dict[str, Any]]] = {
    "file": tasks.process_file,
    "piece": split.process_piece,
    "finish": split.finish,
}


def run_task(kind: str, ctx: Context, *args: Any) -> dict[str, Any]:
    """Run one task (``"file"``, ``"piece"`` or ``"finish"``); an abandoned task returns
    ``{"status": "abandoned"}``."""
    try:
        with tasks.running():
            return TASKS[kind](ctx, *args)
    except tasks.Abandoned:
        return {"status": "abandoned"}
