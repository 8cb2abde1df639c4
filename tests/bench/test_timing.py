"""The shared timing helper: round robin, medians, an untimed set-up before every run."""

import time

from metadeform.bench._timing import SHORT_ROUNDS, interleaved, time_median


def test_interleaved_runs_round_robin_with_a_fresh_setup_each_time():
    log = []
    state = {}

    def setup(name):
        return lambda: (log.append(f"prepare {name}"), state.__setitem__(name, []))

    def run(name):
        def method():
            assert state[name] == []  # every run sees its own fresh input
            state[name].append(1)
            log.append(f"run {name}")

        return method

    seconds = interleaved({"a": run("a"), "b": run("b")}, repeat=2, prepare={"a": setup("a"), "b": setup("b")})
    assert set(seconds) == {"a", "b"} and all(v >= 0 for v in seconds.values())
    # one warm-up run each, then two rounds, each run right after its own set-up
    assert log == ["prepare a", "run a", "prepare b", "run b"] * 3


def test_a_method_without_setup_runs_as_before():
    calls = []
    t = time_median(lambda: calls.append(1), repeat=3)
    assert t >= 0 and len(calls) == 4  # a warm-up and three timed runs
    seconds = interleaved(
        {"a": lambda: calls.append("a"), "b": lambda: calls.append("b")}, 2, prepare={"b": lambda: None}
    )
    assert calls[4:] == ["a", "b"] * 3 and set(seconds) == {"a", "b"}


def test_short_methods_get_more_rounds_among_themselves():
    calls = []

    def slow():
        calls.append("slow")
        time.sleep(0.02)

    seconds = interleaved({"fast": lambda: calls.append("fast"), "slow": slow}, repeat=2, short_s=0.01)
    # a warm-up each, two rounds of both, then the fast one alone to SHORT_ROUNDS * 2 runs
    assert calls.count("slow") == 3
    assert calls.count("fast") == 1 + SHORT_ROUNDS * 2
    assert calls[:6] == ["fast", "slow"] * 3 and set(calls[6:]) == {"fast"}
    assert seconds["slow"] >= 0.02 > seconds["fast"]
