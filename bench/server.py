"""Load benchmark of the HTTP service: ``python -m bench.server [--seconds 10] [--clients 20]``.

Starts ``failsafe serve`` (uvicorn, 2 planner workers) on a loopback port, then for each case runs
``clients`` concurrent httpx.AsyncClient loops for a fixed time and reports requests/s and p50/p99 latency.
Cases: ``/v1/primitives`` (one primitive, 0.05 s samples) and ``/v1/fail-safe`` on a library scenario with a
50 ms budget, with the ST validation on (the default) and off.  Targets (2-core machine): fail-safe p99 <=
budget + 50 ms at 20 clients with no errors; primitives >= 500 requests/s.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
PRIMITIVE = {"vehicle": {"preset": "bmw_320i"}, "state": {"x": 0.0, "y": 0.0, "psi": 0.0, "v": 16.0, "yaw_rate": 0.0},
             "b": -0.8, "s": 1}


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def start_server(workers: int, env: dict[str, str]) -> tuple[subprocess.Popen, str]:
    port = _free_port()
    process = subprocess.Popen(
        [sys.executable, "-m", "failsafe_cli.main", "serve", "--host", "127.0.0.1", "--port", str(port),
         "--workers", str(workers), "--log-level", "warning"],
        cwd=REPO, env={**os.environ, **env}, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True)
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{base}/healthz", timeout=1.0).status_code == 200:
                return process, base
        except httpx.TransportError:
            time.sleep(0.1)
    process.kill()
    raise RuntimeError("the server did not start within 60 s")


def stop_server(process: subprocess.Popen) -> None:
    process.send_signal(signal.SIGINT)
    try:
        process.wait(timeout=20)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=10)


async def load(base: str, path: str, body: dict, clients: int, seconds: float) -> dict:
    """``clients`` closed-loop clients posting ``body`` for ``seconds``; latencies [ms] and outcomes."""
    latencies: list[float] = []
    statuses: dict[int, int] = {}
    terminations: dict[str, int] = {}
    errors = 0
    payload = json.dumps(body).encode()
    stop_at = time.monotonic() + seconds
    limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)
    async with httpx.AsyncClient(base_url=base, timeout=30.0, limits=limits) as client:
        async def one_client() -> None:
            nonlocal errors
            while time.monotonic() < stop_at:
                started = time.perf_counter()
                try:
                    response = await client.post(path, content=payload, headers={"content-type": "application/json"})
                except httpx.HTTPError:
                    errors += 1
                    continue
                latencies.append((time.perf_counter() - started) * 1000.0)
                statuses[response.status_code] = statuses.get(response.status_code, 0) + 1
                if path == "/v1/fail-safe" and response.status_code == 200:
                    termination = response.json()["termination"]
                    terminations[termination] = terminations.get(termination, 0) + 1

        began = time.monotonic()
        await asyncio.gather(*(one_client() for _ in range(clients)))
        elapsed = time.monotonic() - began
    lat = np.array(latencies)
    return {"path": path, "clients": clients, "seconds": round(elapsed, 2), "requests": len(latencies),
            "rps": round(len(latencies) / elapsed, 1), "p50_ms": round(float(np.percentile(lat, 50)), 1),
            "p99_ms": round(float(np.percentile(lat, 99)), 1), "max_ms": round(float(lat.max()), 1),
            "statuses": statuses, "transport_errors": errors, "terminations": terminations}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="load time per case [s]")
    parser.add_argument("--clients", type=int, default=20, help="concurrent clients")
    parser.add_argument("--workers", type=int, default=2, help="planner worker processes")
    parser.add_argument("--budget-ms", type=float, default=50.0, help="planner budget of /v1/fail-safe [ms]")
    parser.add_argument("--scenario", default="stopped-car-ahead", help="library scenario for /v1/fail-safe")
    args = parser.parse_args(argv)
    scenario = json.loads((REPO / "scenarios" / "library" / f"{args.scenario}.json").read_text())
    cases = [
        ("/v1/primitives", PRIMITIVE),
        ("/v1/fail-safe", {**scenario, "options": {"budget_ms": args.budget_ms}}),
        ("/v1/fail-safe", {**scenario, "options": {"budget_ms": args.budget_ms, "validate": False}}),
    ]
    process, base = start_server(args.workers, {"FAILSAFE_API_KEY": ""})
    try:
        print(f"server {base}, {args.workers} workers, {os.cpu_count()} CPUs, {args.clients} clients, "
              f"{args.seconds:g} s per case, scenario {args.scenario}, budget {args.budget_ms:g} ms")
        for path, body in cases:
            asyncio.run(load(base, path, body, 4, 1.0))  # warm-up
            result = asyncio.run(load(base, path, body, args.clients, args.seconds))
            options = body.get("options", {})
            label = path + (" validate=off" if options.get("validate") is False else
                            " validate=on" if path == "/v1/fail-safe" else "")
            target = ""
            if path == "/v1/primitives":
                target = f"target >= 500 req/s: {'met' if result['rps'] >= 500 else 'MISSED'}"
            else:
                ok = result["p99_ms"] <= args.budget_ms + 50 and set(result["statuses"]) == {200}
                target = f"target p99 <= {args.budget_ms + 50:g} ms, no errors: {'met' if ok else 'MISSED'}"
            print(f"{label:32s} {result['rps']:8.1f} req/s  p50 {result['p50_ms']:7.1f} ms  p99 "
                  f"{result['p99_ms']:7.1f} ms  max {result['max_ms']:7.1f} ms  statuses {result['statuses']}  "
                  f"errors {result['transport_errors']}  {result['terminations'] or ''}  [{target}]")
    finally:
        stop_server(process)


if __name__ == "__main__":
    main()
