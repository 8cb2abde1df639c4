"""Solved specs (``metadeform solve``): a spec with ``"solve": "exact"`` written out as a plain spec
whose offsets are the solved ones (:func:`metadeform.solve.solve_exact`), so that any client of
the spec format evaluates the exact deformation.
"""

from __future__ import annotations

from typing import Any

from .errors import SpecError
from .solve import DEFAULT_SAMPLES, MAX_CONDITION, SolveReport, solve_exact

__all__ = ["solve_spec"]


def solve_spec(
    source: Any,
    *,
    samples: int = DEFAULT_SAMPLES,
    max_condition: float = MAX_CONDITION,
    threads: int | None = None,
) -> tuple[dict, SolveReport]:
    """Solve a spec's constraints exactly and return the spec with the solved offsets written in.

    Parameters
    ----------
    source : dict or path
        A spec (``"solve": "exact"`` or not: it is solved either way).
    samples, max_condition, threads
        See :func:`solve_exact`.

    Returns
    -------
    spec : dict
        The spec as given, each constraint entry with its solved ``offset`` and without the
        ``"solve"`` key: a plain spec that any client (MeshLab scripts included) evaluates to the
        exact deformation.
    report : SolveReport
    """
    from .spec import keyed_values, load_spec, parse_constraints, spec_dir

    spec = load_spec(source)
    keyed = keyed_values(spec) if isinstance(spec.get("constraints"), list) else {}
    if keyed:
        raise SpecError(
            f'solve: {next(iter(keyed))} is keyed; a keyed spec with "solve": "exact" is solved at every '
            "frame when it is deformed, and metadeform solve writes one plain spec: give it a spec without keys"
        )
    plain = {k: v for k, v in spec.items() if k != "solve"}
    report = solve_exact(
        parse_constraints(plain, base_dir=spec_dir(source)),
        samples=samples,
        max_condition=max_condition,
        threads=threads,
    )
    entries = [dict(e, offset=report.offsets[i].tolist()) for i, e in enumerate(plain["constraints"])]
    return dict(plain, constraints=entries), report
