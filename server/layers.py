"""Opt-in extras of a plan response for the viewer: the explored tree and the ST-simulated path.

``options.include_tree`` adds ``tree_edges``: the sampled (x, y) paths of the edges the search explored.
``options.include_st_path`` adds ``st_path``: the CommonRoad ST vehicle tracking the plan (the validation's
model, controller and gains), with its lateral error at every control step.  Both are off by default (they
make the answer larger and the ST path costs a second simulation); both are computed after the search, outside
the budget.  They are not planner options: :func:`split_includes` takes them out before the planner sees them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from primitives import FailsafeError

INCLUDE_OPTIONS = ("include_tree", "include_st_path")
DECIMALS = 3  # [m], [rad], [s]: millimetres are more than a picture needs


def split_includes(options: dict[str, Any]) -> tuple[dict[str, Any], dict[str, bool]]:
    """``(planner options, includes)``: the options without the include flags, and the flags that are set.

    Parameters
    ----------
    options : dict
        Plan options as :func:`server.convert.plan_options` returns them.

    Returns
    -------
    planner_options : dict
        A copy of ``options`` without :data:`INCLUDE_OPTIONS`.
    includes : dict of str to bool
        The include flags given (absent ones are off).
    """
    rest = {k: v for k, v in options.items() if k not in INCLUDE_OPTIONS}
    includes = {k: bool(options[k]) for k in INCLUDE_OPTIONS if k in options}
    return rest, includes


def tree_edges(result: Any) -> list[list[list[float]]]:
    """Return the explored edges of ``result`` (a :class:`planner.PlanResult`) as lists of ``[x, y]`` points [m]."""
    return [np.round(np.asarray(edge, dtype=float)[:, :2], DECIMALS).tolist() for edge in result.tree_edges]


def st_path(scenario: Any, result: Any) -> dict[str, Any]:
    """Return the ST vehicle tracking ``result.trajectory`` as the validation simulates it.

    Parameters
    ----------
    scenario : scenarios.Scenario
        The planned scenario (its vehicle chooses the ST parameters).
    result : planner.PlanResult
        A plan with a trajectory of at least two samples.

    Returns
    -------
    dict
        ``{"t", "x", "y", "psi", "lateral_error"}``: parallel lists over the M control steps, t [s], x, y [m],
        psi [rad], lateral_error [m] (signed distance from the plan); or ``{"reason": ...}`` when the ST
        model cannot run (a custom vehicle, a plan of one sample).
    """
    from planner.validation import simulate_tracking, st_parameters_for

    trajectory = np.asarray(result.trajectory, dtype=float)
    if trajectory.ndim != 2 or len(trajectory) < 2:
        return {"reason": "no ST path: the plan has fewer than two samples"}
    try:
        parameters = st_parameters_for(scenario.vehicle, getattr(scenario, "vehicle_preset", None))
    except FailsafeError as error:  # no ST parameters for this vehicle
        return {"reason": f"no ST path: {error}"}
    sim = simulate_tracking(trajectory, scenario.vehicle, parameters)
    columns = {"t": 0, "x": 1, "y": 2, "psi": 3, "lateral_error": 7}
    return {name: np.round(sim[:, i], DECIMALS + 1).tolist() for name, i in columns.items()}


def add_layers(response: dict[str, Any], scenario: Any, result: Any, includes: dict[str, bool]) -> None:
    """Put the layers ``includes`` asks for into ``response`` (the plan-result dict), in place."""
    if includes.get("include_tree"):
        response["tree_edges"] = tree_edges(result)
    if includes.get("include_st_path"):
        response["st_path"] = st_path(scenario, result)
