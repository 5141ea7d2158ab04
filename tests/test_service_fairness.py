"""The real ``failsafe serve`` with one worker: a batch takes turns with other requests, its work is bounded,
and a batch whose client goes away is dropped."""

from __future__ import annotations

import json
import socket
import threading
import time

import httpx
import pytest

from scenarios import library_paths
from server.testing import running_server

LIBRARY = {path.stem: path for path in library_paths()}
SLOW = json.loads(LIBRARY["highway-debris-swerve"].read_text())  # a search of a few hundred ms
QUICK = json.loads(LIBRARY["stopped-car-ahead"].read_text())


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    log_path = tmp_path_factory.mktemp("server") / "server.log"
    with running_server({"FAILSAFE_API_KEY": ""}, workers=1, log_path=log_path) as base:
        yield base, log_path


def batch_body(items: int, budget_ms: float = 240.0) -> dict:
    return {"scenarios": [SLOW] * items, "options": {"budget_ms": budget_ms}}


def test_a_plan_is_answered_while_a_long_batch_runs(server):
    base, _ = server
    done = {}

    def run_batch():
        with httpx.Client(base_url=base, timeout=300.0) as client:
            done["batch"] = client.post("/v1/batch", json=batch_body(32))
        done["batch_at"] = time.monotonic()

    thread = threading.Thread(target=run_batch)
    thread.start()
    time.sleep(0.5)  # the batch is queued (the check below holds whenever it is)
    with httpx.Client(base_url=base, timeout=300.0) as client:
        plan = client.post("/v1/fail-safe", json=QUICK)
    plan_at = time.monotonic()
    thread.join(timeout=300)
    assert plan.status_code == 200, plan.text  # took its turn: at most one batch item ahead of it
    assert done["batch"].status_code == 200
    assert plan_at < done["batch_at"]


def test_the_work_of_one_batch_is_bounded(server):
    base, _ = server
    with httpx.Client(base_url=base, timeout=60.0) as client:
        response = client.post("/v1/batch", json=batch_body(32, 2000.0))
    assert response.status_code == 422, response.text
    item = response.json()["detail"][0]
    assert "max_batch_budget_ms" in item["msg"] and item["limit"] == 8000.0 and item["value"] == 64000.0


def test_a_batch_whose_client_went_away_is_dropped(server):
    base, log_path = server
    host, port = base.removeprefix("http://").split(":")
    body = json.dumps(batch_body(32)).encode()
    with socket.create_connection((host, int(port)), timeout=10) as sock:
        head = (
            f"POST /v1/batch HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nX-Request-ID: gone-batch-1\r\n"
            f"Content-Length: {len(body)}\r\n\r\n"
        )
        sock.sendall(head.encode() + body)
        time.sleep(0.5)
    deadline = time.monotonic() + 60.0
    entry = None
    while entry is None and time.monotonic() < deadline:
        lines = [json.loads(line) for line in log_path.read_text().splitlines() if line.startswith("{")]
        entry = next((line for line in lines if line.get("request_id") == "gone-batch-1"), None)
        time.sleep(0.2)
    assert entry is not None and entry["status"] == 499, entry
    # dropped long before its 32 items of about a quarter second each could have run
    assert entry["duration_ms"] < 32 * 240.0, entry
