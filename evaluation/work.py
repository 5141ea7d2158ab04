"""What a batch worker does for one scenario: load it, plan, and summarize the outcome as one row.

:func:`run_item` never raises for a bad scenario: a file that fails to load or a planner exception becomes an
*error row* (``status = "error"``, ``error = {"type", "message", "stage", "traceback"}``).  Only a dead worker
process (segfault, ``os._exit``, the OOM killer) escapes it; the backends (:mod:`evaluation.backends`) turn
that into an error row too.

A row is a plain JSON-ready dict (one line of ``results.jsonl``; see :class:`evaluation.batch.BatchRow` for the
fields).  Non-finite floats are written as ``null`` so every line is strict JSON.
"""

from __future__ import annotations

import math
import os
import time
import traceback
from dataclasses import asdict, dataclass, is_dataclass
from typing import Any

import numpy as np

from planner import PlanOptions, PlanResult, PlanStatus, plan
from scenarios import Scenario, load_scenario

ERROR_STATUS = "error"  # the row status of a scenario that could not be loaded or planned
FAILURE_STATUSES = (PlanStatus.IMPACT_MINIMIZED.value, PlanStatus.NO_SOLUTION.value)
TRAJECTORY_COLUMNS = ("t", "x", "y", "psi", "v", "yaw_rate")
_TRACEBACK_CHARS = 2000


@dataclass(frozen=True)
class WorkItem:
    """One scenario of a batch, as sent to a worker.

    id : the key of the row (resolved file path, or the scenario name for an in-memory scenario);
    path : file to load in the worker (None for an in-memory ``scenario``);  scenario_class : the group the
    summary reports success rates for;  index : position in the batch (deterministic order).
    """

    id: str
    path: str | None = None
    scenario: Scenario | None = None
    scenario_class: str = ""
    index: int = 0


def run_item(item: WorkItem, options: PlanOptions) -> dict[str, Any]:
    """Load (if needed) and plan ``item``; return its row dict.  Never raises for bad input."""
    started = time.perf_counter()
    row = base_row(item)
    row["worker_pid"] = os.getpid()
    stage = "load"
    try:
        scenario = load_scenario(item.path) if item.scenario is None else item.scenario
        loaded = time.perf_counter()
        row["name"] = scenario.name
        stage = "plan"
        result = plan(scenario, options)
        planned = time.perf_counter()
        row.update(summarize_result(result))
    except Exception as error:  # noqa: BLE001 - every failure of one scenario becomes its error row
        row["status"] = ERROR_STATUS
        row["error"] = error_dict(error, stage)
        row["timing_ms"] = {"load": None, "plan": None, "total": (time.perf_counter() - started) * 1e3}
        if stage == "plan":
            row["timing_ms"]["load"] = (loaded - started) * 1e3
        return row
    row["timing_ms"] = {
        "load": (loaded - started) * 1e3,
        "plan": (planned - loaded) * 1e3,
        **{f"planner_{key}": _finite_or_none(value) for key, value in result.timing_ms.items()},
        "total": (time.perf_counter() - started) * 1e3,
    }
    return row


def base_row(item: WorkItem) -> dict[str, Any]:
    """The row fields known before planning (also the start of an error row made by a backend)."""
    return {
        "id": item.id,
        "index": item.index,
        "name": item.scenario.name if item.scenario is not None else None,
        "source": item.path,
        "class": item.scenario_class,
        "status": ERROR_STATUS,
        "termination": None,
        "planner": None,
        "primitives": [],
        "stop_state": None,
        "min_clearance": None,
        "cost": None,
        "contact": None,
        "reason": None,
        "validation": None,
        "timing_ms": {"load": None, "plan": None, "total": None},
        "error": None,
        "attempts": 1,
        "trajectory": None,
    }


def summarize_result(result: PlanResult) -> dict[str, Any]:
    """The row fields of a plan result: the plan summary, validation, and the trajectory of a failure."""
    validation = jsonable(_validation_dict(result.validation))
    out: dict[str, Any] = {
        "status": result.status.value,
        "termination": result.termination.value,
        "planner": result.planner,
        "primitives": [p.to_dict() for p in result.primitives],
        "stop_state": jsonable(result.stop_state),
        "min_clearance": _finite_or_none(result.min_clearance),
        "cost": _finite_or_none(result.cost),
        "contact": jsonable(result.contact.to_dict()) if result.contact is not None else None,
        "reason": result.reason or None,
        "validation": validation,
        "stats": jsonable(dict(result.stats)),
    }
    failed_validation = validation is not None and validation.get("passed") is False
    if result.status.value in FAILURE_STATUSES or failed_validation:
        # Kept for the per-scenario failure plots; successful rows stay small.
        out["trajectory"] = {
            name: jsonable(result.trajectory[:, i].tolist()) if result.trajectory.size else []
            for i, name in enumerate(TRAJECTORY_COLUMNS)
        }
    return out


def error_dict(error: BaseException, stage: str) -> dict[str, str]:
    """``{"type", "message", "stage", "traceback"}`` of an exception (the traceback's last 2000 characters)."""
    text = "".join(traceback.format_exception(type(error), error, error.__traceback__))
    return {"type": type(error).__name__, "message": str(error), "stage": stage, "traceback": text[-_TRACEBACK_CHARS:]}


def _validation_dict(validation: Any) -> dict[str, Any] | None:
    """The validation as a dict, whether the planner gives a dict, a dataclass or an object with ``to_dict``."""
    if validation is None:
        return None
    if isinstance(validation, dict):
        return dict(validation)
    if hasattr(validation, "to_dict"):
        return dict(validation.to_dict())
    if is_dataclass(validation):
        return asdict(validation)
    return {
        name: getattr(validation, name)
        for name in ("model", "passed", "max_lateral_error", "collision_free", "reason")
        if hasattr(validation, name)
    }


def _finite_or_none(value: Any) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def jsonable(value: Any) -> Any:
    """``value`` with numpy scalars/arrays turned into Python values and non-finite floats into None."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return str(value)
