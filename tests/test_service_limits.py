"""The real ``failsafe serve`` bounds what one client can hold: request read timeout, header size, connections;
a client that goes away during its upload is logged as a client disconnect, not a 500."""

from __future__ import annotations

import json
import socket
import time

import pytest

from scenarios import library_paths
from server.testing import running_server

LIBRARY = sorted(library_paths())

READ_TIMEOUT_S = 1.0
CLOSE_WITHIN_S = 30.0  # generous: the server closes after READ_TIMEOUT_S, the test waits at most this


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    log_path = tmp_path_factory.mktemp("server") / "server.log"
    env = {
        "FAILSAFE_API_KEY": "",
        "FAILSAFE_READ_TIMEOUT_S": str(READ_TIMEOUT_S),
        "FAILSAFE_MAX_HEADER_BYTES": "8192",
        "FAILSAFE_MAX_CONNECTIONS": "8",
    }
    with running_server(env, workers=1, log_path=log_path) as base:
        host, port = base.removeprefix("http://").split(":")
        yield (host, int(port)), log_path


def read_until_closed(sock: socket.socket) -> bytes:
    """Everything the server sends until it closes the connection (fails if it is still open after the bound)."""
    sock.settimeout(CLOSE_WITHIN_S)
    received = b""
    deadline = time.monotonic() + CLOSE_WITHIN_S
    while time.monotonic() < deadline:
        try:
            chunk = sock.recv(65536)
        except TimeoutError:
            break
        except ConnectionResetError:
            return received
        if not chunk:
            return received
        received += chunk
    pytest.fail(f"the server kept the connection open for {CLOSE_WITHIN_S} s")


def test_partial_headers_are_closed_after_the_read_timeout(server):
    address, _ = server
    with socket.create_connection(address, timeout=10) as sock:
        sock.sendall(b"POST /v1/fail-safe HTTP/1.1\r\nHost: x\r\nContent-Type: appl")
        read_until_closed(sock)


def test_partial_body_is_closed_and_logged_as_a_client_disconnect(server):
    address, log_path = server
    with socket.create_connection(address, timeout=10) as sock:
        head = b"POST /v1/fail-safe HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
        sock.sendall(head + b"X-Request-ID: slow-body-1\r\nContent-Length: 5000\r\n\r\n" + b'{"name": "' + b"a" * 100)
        read_until_closed(sock)
    deadline = time.monotonic() + CLOSE_WITHIN_S
    while time.monotonic() < deadline:
        lines = [json.loads(line) for line in log_path.read_text().splitlines() if line.startswith("{")]
        entry = next((line for line in lines if line.get("request_id") == "slow-body-1"), None)
        if entry is not None:
            break
        time.sleep(0.2)
    assert entry is not None, "no access log line for the request"
    assert entry["status"] == 499 and entry["client_disconnected"] is True, entry


def test_a_huge_header_is_refused(server):
    address, _ = server
    with socket.create_connection(address, timeout=10) as sock:
        sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Big: ")
        try:
            for _ in range(200):  # 2 MB of one header line; the server stops reading long before
                sock.sendall(b"a" * 10_000)
        except (BrokenPipeError, ConnectionResetError):
            return
        answer = read_until_closed(sock)
    assert not answer.startswith(b"HTTP/1.1 200"), answer[:200]


def test_connections_beyond_the_limit_get_503(server):
    address, _ = server
    answers = []
    for _ in range(5):  # the idle connections close after the read timeout: retry should the machine stall
        idle = [socket.create_connection(address, timeout=10) for _ in range(10)]
        try:
            with socket.create_connection(address, timeout=30) as sock:
                sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
                answers.append(read_until_closed(sock))
        finally:
            for sock in idle:
                sock.close()
        if answers[-1].startswith(b"HTTP/1.1 503"):
            return
    pytest.fail(f"no 503 beyond max_connections: {[a[:40] for a in answers]}")


def test_a_slow_upload_keeps_its_budget_and_costs_no_worker(tmp_path):
    """Headers, then the body 2.5 s later, with a 100 ms budget: planned (the budget counts from the body's
    arrival), no negative guard, no worker replaced.  Runs on a server whose read timeout exceeds the pause."""
    document = {**json.loads(LIBRARY[0].read_text()), "options": {"budget_ms": 100.0}}
    body = json.dumps(document).encode()
    log_path = tmp_path / "server.log"
    with running_server(
        {"FAILSAFE_API_KEY": "", "FAILSAFE_READ_TIMEOUT_S": "30"}, workers=1, log_path=log_path
    ) as base:
        host, port = base.removeprefix("http://").split(":")
        with socket.create_connection((host, int(port)), timeout=60) as sock:
            head = (
                "POST /v1/fail-safe HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nConnection: close\r\n"
                f"Content-Length: {len(body)}\r\n\r\n"
            )
            sock.sendall(head.encode())
            time.sleep(2.5)
            sock.sendall(body)
            answer = read_until_closed(sock)
    assert answer.startswith(b"HTTP/1.1 200"), answer[:400]
    assert "replacing a worker" not in log_path.read_text()
