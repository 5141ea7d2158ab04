"""Shared cases and helpers of the primitives tests (no dependency on the implementation under test)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import reference_models as rm

from primitives import State, VehicleParams

GOLDEN_PATH = Path(__file__).resolve().parent / "data" / "golden-primitives.json"
GOLDEN_PARAMS = {"a_max": 10.0, "r_turn": 12.5, "wheelbase": 2.578}
GOLDEN_PSI0 = 0.3


@dataclass(frozen=True)
class Case:
    name: str
    state: State
    params: VehicleParams
    b: float
    s: int

    def __str__(self) -> str:  # readable pytest ids and failure messages
        st, p = self.state, self.params
        return (
            f"{self.name}: v0={st.v!r} yaw_rate0={st.yaw_rate!r} psi0={st.psi!r} b={self.b!r} s={self.s} "
            f"a_max={p.a_max!r} r_turn={p.r_turn!r} L={p.wheelbase!r} steer_rate_max={p.steer_rate_max!r}"
        )


def load_golden():
    """The golden cases of the design card (a copy in tests/data)."""
    return json.loads(GOLDEN_PATH.read_text())["cases"]


def golden_case(entry) -> Case:
    params = VehicleParams(steer_rate_max=entry["steer_rate_max"], **GOLDEN_PARAMS)
    state = State(0.0, 0.0, GOLDEN_PSI0, entry["v0"], entry["yaw_rate0"])
    return Case(f"golden-{entry['type']}{'+' if entry['s'] > 0 else '-'}", state, params, entry["b"], entry["s"])


def _type_cases() -> list[Case]:
    """One explicit case per type A..I and straight braking, both s (the golden cases plus others with
    CommonRoad-like parameters, a start heading != 0 and an offset start position)."""
    cases = [golden_case(e) for e in load_golden()]
    bmw = VehicleParams.preset("bmw_320i")
    fast = VehicleParams(a_max=9.0, r_turn=6.0, wheelbase=2.6, steer_rate_max=3.0)
    extra = [
        # (name, params, v0, fraction of the yaw limit, b)
        ("bmw-A", fast, 8.0, 0.0, -0.9),
        ("bmw-B", bmw, 12.0, 0.5, -0.8),
        ("bmw-C", bmw, 2.0, 0.0, -0.1),
        ("bmw-D", bmw, 14.0, 1.0, -0.9),
        ("bmw-E", fast, 8.0, 1.0, -0.97),
        ("bmw-F", bmw, 3.0, 1.0, -0.4),
        ("bmw-G", bmw, 20.0, 0.3, -0.98),
        ("bmw-H", bmw, 20.0, 1.0, -0.98),
        ("bmw-I", bmw, 6.0, -0.2, -0.8),
    ]
    for name, params, v0, frac, b in extra:
        for s in (1, -1):
            yaw = rm.yaw_limit(params, b, v0, frac, s)
            cases.append(Case(f"{name}{'+' if s > 0 else '-'}", State(3.0, -2.0, -1.1, v0, yaw), params, b, s))
    for s in (1, -1):
        cases.append(Case(f"straight{'+' if s > 0 else '-'}", State(1.0, 2.0, 0.7, 15.0, 0.0), bmw, -1.0, s))
    return cases


TYPE_CASES = _type_cases()


def expected_kind(name: str) -> str:
    return "straight" if name.startswith("straight") else name[-2]


def random_case(rng: np.random.Generator, i: int = 0) -> Case:
    """One start over the whole admissible space (v0 0.5-40 m/s, steering 0.05-10 rad/s, b in [-1, -0.01],
    start yaw rates of both signs up to the limit, some exactly on it)."""
    params = VehicleParams(
        a_max=float(rng.uniform(3.0, 12.0)),
        r_turn=float(rng.uniform(3.0, 20.0)),
        wheelbase=float(rng.uniform(2.2, 3.5)),
        steer_rate_max=float(np.exp(rng.uniform(math.log(0.05), math.log(10.0)))),
    )
    v0 = float(rng.uniform(0.5, 40.0))
    r = rng.uniform()
    b = -1.0 if r < 0.04 else (-0.01 if r < 0.08 else float(rng.uniform(-1.0, -0.01)))
    s = int(rng.choice([1, -1]))
    r = rng.uniform()
    frac = 1.0 if r < 0.12 else (-1.0 if r < 0.2 else (0.0 if r < 0.28 else float(rng.uniform(-1.0, 1.0))))
    yaw = 0.0 if b == -1.0 else rm.yaw_limit(params, b, v0, frac, s)
    state = State(
        float(rng.uniform(-50, 50)),
        float(rng.uniform(-50, 50)),
        float(rng.uniform(-math.pi, math.pi)),
        v0,
        yaw,
    )
    return Case(f"random-{i}", state, params, b, s)


def random_cases(seed: int, n: int) -> list[Case]:
    rng = np.random.default_rng(seed)
    return [random_case(rng, i) for i in range(n)]


def dense_times(t_stop: float, segments=(), n: int = 400) -> np.ndarray:
    """n evenly spaced times on [0, t_stop] plus every breakpoint and points just around it."""
    t = np.linspace(0.0, t_stop, n)
    extra = []
    for _, t0, t1, *_ in segments:
        for tb in (t0, t1):
            extra.extend([tb, tb - 1e-9 * t_stop, tb + 1e-9 * t_stop])
    return np.clip(np.unique(np.concatenate([t, extra])), 0.0, t_stop)


def pos_err(a, b) -> float:
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.hypot(a[..., 0] - b[..., 0], a[..., 1] - b[..., 1])))


def psi_err(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a)[..., 2] - np.asarray(b)[..., 2])))
