"""A real interruption: ``failsafe batch`` is SIGKILLed (with its workers) after some rows, then ``--resume``
finishes the run with every scenario exactly once and the rows written before the kill untouched."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from scenarios import generate_scenarios, save_scenario

COUNT = 15
KILL_AFTER_ROWS = 3
WAIT_S = 90.0  # bounded wait for the first rows (worker start-up included)


def _complete_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    data = path.read_bytes()
    return [json.loads(line) for line in data[: data.rfind(b"\n") + 1].splitlines() if line.strip()]


def test_kill_then_resume_gives_every_scenario_once(tmp_path):
    scenarios = tmp_path / "scenarios"
    scenarios.mkdir()
    for i, scenario in enumerate(generate_scenarios(seed=21, count=COUNT, density=6.0)):
        save_scenario(scenario, scenarios / f"s{i:02d}.json")
    out = tmp_path / "out"
    # One worker and a 250 ms budget with no node limit: a few seconds of work, time to kill in the middle.
    command = [
        sys.executable,
        "-m",
        "failsafe_cli.main",
        "batch",
        str(scenarios),
        "--out",
        str(out),
        "--workers",
        "1",
        "--budget-ms",
        "250",
        "--max-expansions",
        "100000",
        "--no-plots",
        "--no-progress",
    ]
    results = out / "results.jsonl"
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + WAIT_S
        while len(_complete_rows(results)) < KILL_AFTER_ROWS:
            assert process.poll() is None, f"the batch ended before the kill: {process.stderr.read().decode()}"
            assert time.monotonic() < deadline, f"no {KILL_AFTER_ROWS} rows after {WAIT_S} s"
            time.sleep(0.02)
        os.killpg(process.pid, signal.SIGKILL)  # the CLI, its pool workers and the forkserver
        process.wait(timeout=30)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
        process.stderr.close()
    assert process.returncode == -signal.SIGKILL
    before = results.read_bytes()
    done_before = _complete_rows(results)
    assert KILL_AFTER_ROWS <= len(done_before) < COUNT, "the kill must land in the middle of the run"

    resumed = subprocess.run([*command, "--resume"], capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    rows = _complete_rows(results)
    ids = [row["id"] for row in rows]
    expected = sorted(str(p.resolve()) for p in scenarios.glob("*.json"))
    assert sorted(ids) == expected and len(ids) == len(set(ids)) == COUNT  # every scenario exactly once
    intact = before[: before.rfind(b"\n") + 1]
    assert results.read_bytes().startswith(intact)  # rows finished before the kill were not redone
    assert all(row["status"] != "error" for row in rows)
    assert f"| scenarios | {COUNT} |" in (out / "summary.md").read_text()
    assert (
        f"resumed: {len(done_before)} row(s) from the earlier run, {COUNT - len(done_before)} planned now"
        in resumed.stderr
    )


def _descendants(pid: int) -> set[int]:
    found: set[int] = set()
    stack = [pid]
    while stack:
        current = stack.pop()
        for task in Path(f"/proc/{current}/task").glob("*"):
            try:
                children = (task / "children").read_text().split()
            except OSError:
                continue
            for child in map(int, children):
                if child not in found:
                    found.add(child)
                    stack.append(child)
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
def test_workers_do_not_outlive_a_killed_parent(tmp_path):
    scenarios = tmp_path / "scenarios"
    scenarios.mkdir()
    for i, scenario in enumerate(generate_scenarios(seed=22, count=8, density=6.0)):
        save_scenario(scenario, scenarios / f"s{i:02d}.json")
    out = tmp_path / "out"
    command = [
        sys.executable,
        "-m",
        "failsafe_cli.main",
        "batch",
        str(scenarios),
        "--out",
        str(out),
        "--workers",
        "2",
        "--budget-ms",
        "400",
        "--max-expansions",
        "100000",
        "--no-plots",
        "--no-progress",
    ]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    children: set[int] = set()
    try:
        deadline = time.monotonic() + WAIT_S
        while not _complete_rows(out / "results.jsonl"):
            assert process.poll() is None and time.monotonic() < deadline
            time.sleep(0.02)
        children = _descendants(process.pid)
        assert len(children) >= 2  # the pool workers (and the forkserver)
        process.kill()  # the parent alone, not its process group
        process.wait(timeout=30)
        deadline = time.monotonic() + 20.0
        while any(_alive(pid) for pid in children) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not [pid for pid in children if _alive(pid)], "orphaned batch workers"
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        for pid in children:  # only if the test failed: do not leave them behind
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
