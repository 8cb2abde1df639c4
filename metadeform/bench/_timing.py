"""Timing helpers shared by the benchmark sections: medians, and methods timed round robin so that
the machine's drift (other processes, frequency, caches) falls on every method alike."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping

import numpy as np

__all__ = ["time_median", "interleaved", "SHORT_S", "SHORT_ROUNDS"]

#: Runs shorter than this (seconds, the median of a method's first rounds) are sampled
#: ``SHORT_ROUNDS`` times as often by the sections that ask for it (``short_s=SHORT_S``): a run of a
#: few milliseconds is one sample of the machine's noise, and a busy neighbour's burst of a second
#: or two covers several rounds of runs of a tenth of a second, so their medians need more of them
#: (runs under half a second: the core's 1e7-point rows too, not culled numpy's).
SHORT_S = 0.5
SHORT_ROUNDS = 5


def time_median(fn: Callable[[], object], repeat: int = 5, budget_s: float = 20.0) -> float:
    """Median wall time of ``fn()`` in seconds over up to ``repeat`` runs (after one warm-up run,
    skipped when a single run already takes over a second); stops early past ``budget_s``."""
    return interleaved({"fn": fn}, repeat, budget_s)["fn"]


def interleaved(
    fns: Mapping[str, Callable[[], object]],
    repeat: int = 5,
    budget_s: float = 60.0,
    prepare: Mapping[str, Callable[[], object]] | None = None,
    short_s: float = 0.0,
) -> dict[str, float]:
    """Median wall time in seconds of each method, the methods run round robin.

    Each method runs once to warm up (a run over a second counts as a timed one), then the rounds
    run every method once, in the same order, until ``repeat`` rounds are done or ``budget_s``
    seconds are spent (at least one timed round always runs).

    Parameters
    ----------
    fns : mapping of str to callable
        The methods, by name; each called without arguments.
    repeat : int
        Rounds.
    budget_s : float
        Seconds after which no new round starts.
    prepare : mapping of str to callable, optional
        Set-up called, untimed, before every run of the method of the same name (say, a fresh
        input that the method changes in place).
    short_s : float
        Once every method has its ``repeat`` rounds, the methods whose median run is shorter than
        this (seconds) go on round robin among themselves, to ``SHORT_ROUNDS * repeat`` rounds in
        all (within ``budget_s``); 0 (default): no extra rounds.

    Returns
    -------
    dict of str to float
        Median seconds per method, by name.
    """
    times: dict[str, list[float]] = {k: [] for k in fns}
    ready = dict(prepare or {})
    spent = 0.0
    short: list[str] | None = None  # the methods of the extra rounds, chosen once
    for k, fn in fns.items():
        if k in ready:
            ready[k]()
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        spent += dt
        if dt >= 1.0:
            times[k].append(dt)
    while True:
        need = [k for k in fns if len(times[k]) < repeat]
        if not need and short_s > 0:
            if short is None:
                short = [k for k in fns if np.median(times[k]) < short_s]
            need = [k for k in short if len(times[k]) < SHORT_ROUNDS * repeat]
        if not need or (spent >= budget_s and all(times[k] for k in fns)):
            break
        for k in need:
            if k in ready:
                ready[k]()
            t0 = time.perf_counter()
            fns[k]()
            dt = time.perf_counter() - t0
            times[k].append(dt)
            spent += dt
    return {k: float(np.median(v)) for k, v in times.items()}
