"""Planner outcomes as values: the status enum, the budget object and the plan result."""

from __future__ import annotations

import contextlib
import enum
import gc
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np


class PlanStatus(enum.StrEnum):
    """What the planner found."""

    COLLISION_FREE = "collision_free"  # a trajectory to standstill that touches nothing and stays on the road
    IMPACT_MINIMIZED = "impact_minimized"  # no clear stop found: the one with the lowest speed at first contact
    NO_SOLUTION = "no_solution"  # nothing to plan from (e.g. an inadmissible start); see ``reason``


class Termination(enum.StrEnum):
    """Why the search stopped."""

    OPTIMAL = "optimal"  # the best solution's cost is below every open node's lower bound
    EXHAUSTED = "exhausted"  # every node up to max_depth was expanded
    EXPANSION_LIMIT = "expansion_limit"  # max_expansions reached (deterministic)
    TIMEOUT = "timeout"  # the time budget ran out: best so far
    SOLVED = "solved"  # a solution, not proven optimal (the OMPL backend stops at its first goal state)
    INVALID_START = "invalid_start"


@dataclass
class Budget:
    """A time budget, passed to ``solve`` (like OMPL's PlannerTerminationCondition).

    ``Budget(100)`` allows 100 ms from the moment it is started (``start()`` is called by ``solve``).
    """

    milliseconds: float
    _deadline: float = field(default=math.inf, init=False, repr=False)
    _started: float = field(default=math.nan, init=False, repr=False)

    def start(self) -> Budget:
        self._started = time.perf_counter()
        self._deadline = self._started + self.milliseconds / 1000.0
        return self

    def expired(self, reserve_ms: float = 0.0) -> bool:
        """True once the budget, less ``reserve_ms`` kept for later work, is spent."""
        return time.perf_counter() >= self._deadline - reserve_ms / 1000.0

    def remaining_s(self) -> float:
        return max(0.0, self._deadline - time.perf_counter())

    def elapsed_ms(self) -> float:
        return (time.perf_counter() - self._started) * 1000.0


@contextlib.contextmanager
def collection_paused():
    """No cyclic garbage collection inside a budget: a full collection in a long-running process takes tens of
    milliseconds (33 ms measured in one process after 300 plans), more than any reserve kept for it.  Reference
    counting still frees the search's objects at once; cycles wait for the next collection after the plan."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


@dataclass(frozen=True)
class PrimitiveStep:
    """One primitive of a plan: braking factor b [-], steering s, duration [s], Extended-Model type."""

    b: float
    s: int
    duration: float
    kind: str

    def to_dict(self) -> dict[str, Any]:
        return {"b": self.b, "s": self.s, "duration": self.duration, "kind": self.kind}


@dataclass(frozen=True)
class Contact:
    """First contact of an impact-minimizing trajectory: time [s], obstacle id ("road" = road boundary), speed [m/s]."""

    time: float
    obstacle_id: str
    speed: float

    def to_dict(self) -> dict[str, Any]:
        return {"time": self.time, "obstacle_id": self.obstacle_id, "speed": self.speed}


@dataclass(frozen=True)
class PlanResult:
    """The planner's answer (see CONTRACTS.md "Plan result").

    trajectory : (N, 6) ndarray of t [s], x [m], y [m], psi [rad], v [m/s], yaw_rate [rad/s], ending at the stop
    (empty for no_solution).  tree_edges : sampled (x, y) paths of the explored edges, for plots.
    """

    status: PlanStatus
    trajectory: np.ndarray
    primitives: tuple[PrimitiveStep, ...] = ()
    min_clearance: float | None = None
    cost: float | None = None
    contact: Contact | None = None
    reason: str = ""
    termination: Termination = Termination.EXHAUSTED
    planner: str = "tree"
    timing_ms: dict[str, float] = field(default_factory=dict)
    stats: dict[str, int] = field(default_factory=dict)
    validation: dict[str, Any] | None = None
    tree_edges: tuple[np.ndarray, ...] = field(default=(), repr=False, compare=False)

    @property
    def stop_state(self) -> dict[str, float] | None:
        if self.trajectory.size == 0:
            return None
        last = self.trajectory[-1]
        return {
            "x": float(last[1]),
            "y": float(last[2]),
            "psi": float(last[3]),
            "v": float(last[4]),
            "yaw_rate": float(last[5]),
        }

    def to_dict(self) -> dict[str, Any]:
        """The plan-result JSON of CONTRACTS.md."""
        columns = ("t", "x", "y", "psi", "v", "yaw_rate")
        trajectory = {
            name: self.trajectory[:, i].tolist() if self.trajectory.size else [] for i, name in enumerate(columns)
        }
        out: dict[str, Any] = {
            "status": self.status.value,
            "trajectory": trajectory,
            "primitives": [p.to_dict() for p in self.primitives],
            "stop_state": self.stop_state,
            "min_clearance": self.min_clearance,
            "cost": self.cost,
            "termination": self.termination.value,
            "planner": self.planner,
            "validation": self.validation,
            "timing_ms": dict(self.timing_ms),
            "stats": dict(self.stats),
        }
        if self.contact is not None:
            out["contact"] = self.contact.to_dict()
        if self.reason:
            out["reason"] = self.reason
        return out
