"""Worker crashes: a scenario whose worker dies (os._exit, SIGSEGV) becomes an error row and the others finish;
one that crashes only once is re-run and keeps its real row.  No public input makes the planner crash a process,
so the crash comes from a work function passed to ``evaluate`` (the documented ``work`` parameter), which then
calls the normal :func:`evaluation.work.run_item`; pools, processes and deaths are real."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import pytest

from evaluation.batch import BatchConfig, evaluate
from evaluation.work import run_item
from scenarios import generate_scenarios, save_scenario

FAST = {"max_expansions": 50}


def crashing_work(item, options):
    """run_item, except that files named crash-exit*, crash-segv* kill their worker, crash-once* the first time."""
    name = Path(item.path).stem
    if name.startswith("crash-exit"):
        os._exit(3)
    if name.startswith("crash-segv"):
        os.kill(os.getpid(), signal.SIGSEGV)
    if name.startswith("crash-once"):
        marker = Path(item.path).with_suffix(".crashed")
        if not marker.exists():
            marker.touch()
            os._exit(4)
    return run_item(item, options)


@pytest.fixture
def crash_folder(tmp_path):
    folder = tmp_path / "scenarios"
    folder.mkdir()
    names = ["a-ok", "b-ok", "crash-exit", "c-ok", "crash-once", "d-ok", "crash-segv", "e-ok", "f-ok"]
    for name, scenario in zip(names, generate_scenarios(seed=8, count=len(names)), strict=True):
        save_scenario(scenario, folder / f"{name}.json")
    return folder


def _check(results, out: Path) -> None:
    rows = {Path(row.id).stem: row for row in results.rows}
    assert len(rows) == 9
    lines = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert sorted(row["id"] for row in lines) == sorted(row.id for row in results.rows)  # once each
    for name in ("crash-exit", "crash-segv"):
        assert rows[name].status == "error" and rows[name].error["type"] == "WorkerCrashed", rows[name]
        assert rows[name].error["stage"] == "worker" and rows[name].attempts == 2
    for name, row in rows.items():
        if name.endswith("-ok") or name == "crash-once":
            assert not row.is_error, (name, row.error)
            assert row.primitives and row.timing_ms["plan"] > 0
    assert results.summary.errors == 2


def test_local_pool_survives_worker_crashes(crash_folder, tmp_path):
    out = tmp_path / "out"
    results = evaluate(
        [crash_folder], BatchConfig(workers=2, budget_ms=50.0, plan_options=FAST), out_dir=out, work=crashing_work
    )
    _check(results, out)
    rows = {Path(row.id).stem: row for row in results.rows}
    assert rows["crash-once"].attempts == 2  # re-run alone after the crash, then fine
    # An item still running on the other worker when one dies is re-run too (it cannot be cleared): at most one
    # per break of the pool (crash-exit, crash-segv, crash-once: three), whichever the race makes it.
    rerun = [name for name, row in rows.items() if name.endswith("-ok") and row.attempts == 2]
    assert len(rerun) <= 3, rerun
    assert all(row.attempts in (1, 2) for row in rows.values())


def test_dask_survives_worker_crashes(crash_folder, tmp_path):
    pytest.importorskip("distributed")
    out = tmp_path / "out"
    results = evaluate(
        [crash_folder],
        BatchConfig(backend="dask", workers=2, budget_ms=50.0, plan_options=FAST),
        out_dir=out,
        work=crashing_work,
    )
    _check(results, out)
