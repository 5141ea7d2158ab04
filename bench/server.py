"""Load benchmark of the HTTP service: ``python -m bench.server [--seconds 10] [--clients 20]``.

Starts ``failsafe serve`` (uvicorn, 2 planner workers) on a loopback port, then for each case runs
``clients`` concurrent closed-loop clients for a fixed time and reports requests/s and p50/p99 latency.
Cases: ``/v1/primitives`` (one primitive, 0.05 s samples) and ``/v1/fail-safe`` on a library scenario with a
50 ms budget, with the ST validation on (the default) and off.  Targets (2-core machine): fail-safe p99 <=
budget + 50 ms at 20 clients with no errors; primitives >= 500 requests/s.

The load generator shares the machine's cores with the server, so it is kept light: ``--client raw`` (the
default) speaks HTTP/1.1 keep-alive over asyncio streams (a few µs per request), ``--client httpx`` uses
httpx.AsyncClient (much more CPU per request: at a few hundred requests/s it takes most of a core from the
server).  The client's own CPU share is printed.  ``--repeat N`` runs every case N times and prints the medians;
``--baseline DIR`` also serves from another checkout (e.g. ``git archive <commit> | tar -x -C DIR``) and
measures it in the same run, alternating with this one, so that both see the same background load.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import resource
import statistics
import time
from pathlib import Path

import httpx
import numpy as np

from server.testing import running_server

REPO = Path(__file__).resolve().parents[1]
PRIMITIVE = {
    "vehicle": {"preset": "bmw_320i"},
    "state": {"x": 0.0, "y": 0.0, "psi": 0.0, "v": 16.0, "yaw_rate": 0.0},
    "b": -0.8,
    "s": 1,
}


class _RawConnection:
    """One keep-alive HTTP/1.1 connection that posts a fixed JSON body and reads the answer (Content-Length)."""

    def __init__(self, base: str, path: str, payload: bytes) -> None:
        host, port = base.removeprefix("http://").split(":")
        self.host, self.port = host, int(port)
        self.request = (
            f"POST {path} HTTP/1.1\r\nhost: {host}:{port}\r\ncontent-type: application/json\r\n"
            f"content-length: {len(payload)}\r\n\r\n"
        ).encode() + payload
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None

    async def post(self) -> tuple[int, bytes]:
        if self.writer is None:
            self.reader, self.writer = await asyncio.open_connection(self.host, self.port)
        assert self.reader is not None
        self.writer.write(self.request)
        head = await self.reader.readuntil(b"\r\n\r\n")
        lines = head.split(b"\r\n")
        status = int(lines[0].split()[1])
        length, close = 0, False
        for line in lines[1:]:
            name, _, value = line.partition(b":")
            name = name.strip().lower()
            if name == b"content-length":
                length = int(value)
            elif name == b"connection" and value.strip().lower() == b"close":
                close = True
        body = await self.reader.readexactly(length)
        if close:
            await self.close()
        return status, body

    async def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.reader = self.writer = None


class _Tally:
    """What the clients of one case saw: latencies [ms], statuses, the terminations of fail-safe answers and
    transport errors."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.latencies: list[float] = []
        self.statuses: dict[int, int] = {}
        self.terminations: dict[str, int] = {}
        self.errors = 0

    def answer(self, started: float, status: int, body: bytes) -> None:
        """An answer to a request sent at ``started`` (time.perf_counter)."""
        self.latencies.append((time.perf_counter() - started) * 1000.0)
        self.statuses[status] = self.statuses.get(status, 0) + 1
        if self.path == "/v1/fail-safe" and status == 200:
            termination = json.loads(body)["termination"]
            self.terminations[termination] = self.terminations.get(termination, 0) + 1

    def summary(self, clients: int, elapsed: float) -> dict:
        lat = np.array(self.latencies) if self.latencies else np.array([math.nan])
        return {
            "path": self.path,
            "clients": clients,
            "seconds": round(elapsed, 2),
            "requests": len(self.latencies),
            "rps": round(len(self.latencies) / elapsed, 1),
            "p50_ms": round(float(np.percentile(lat, 50)), 1),
            "p99_ms": round(float(np.percentile(lat, 99)), 1),
            "max_ms": round(float(lat.max()), 1),
            "statuses": self.statuses,
            "transport_errors": self.errors,
            "terminations": self.terminations,
        }


async def load_raw(base: str, path: str, body: dict, clients: int, seconds: float) -> dict:
    """Like :func:`load`, with :class:`_RawConnection` clients (much less client CPU per request)."""
    tally = _Tally(path)
    payload = json.dumps(body).encode()
    stop_at = time.monotonic() + seconds

    async def one_client() -> None:
        connection = _RawConnection(base, path, payload)
        try:
            while time.monotonic() < stop_at:
                started = time.perf_counter()
                try:
                    status, answer = await asyncio.wait_for(connection.post(), timeout=30.0)
                except (OSError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, TimeoutError):
                    tally.errors += 1
                    await connection.close()
                    continue
                tally.answer(started, status, answer)
        finally:
            await connection.close()

    began = time.monotonic()
    await asyncio.gather(*(one_client() for _ in range(clients)))
    return tally.summary(clients, time.monotonic() - began)


async def load(base: str, path: str, body: dict, clients: int, seconds: float) -> dict:
    """``clients`` closed-loop clients posting ``body`` for ``seconds``; latencies [ms] and outcomes."""
    tally = _Tally(path)
    payload = json.dumps(body).encode()
    stop_at = time.monotonic() + seconds
    limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)
    async with httpx.AsyncClient(base_url=base, timeout=30.0, limits=limits) as client:

        async def one_client() -> None:
            while time.monotonic() < stop_at:
                started = time.perf_counter()
                try:
                    response = await client.post(path, content=payload, headers={"content-type": "application/json"})
                except httpx.HTTPError:
                    tally.errors += 1
                    continue
                tally.answer(started, response.status_code, response.content)

        began = time.monotonic()
        await asyncio.gather(*(one_client() for _ in range(clients)))
        elapsed = time.monotonic() - began
    return tally.summary(clients, elapsed)


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def run_case(base: str, path: str, body: dict, args: argparse.Namespace) -> dict:
    runner = load_raw if args.client == "raw" else load
    asyncio.run(runner(base, path, body, 4, 1.0))  # warm-up
    cpu, began = _cpu_s(), time.monotonic()
    result = asyncio.run(runner(base, path, body, args.clients, args.seconds))
    result["client_cpu"] = (_cpu_s() - cpu) / (time.monotonic() - began)
    return result


def _line(label: str, result: dict, args: argparse.Namespace) -> str:
    if result["path"] == "/v1/primitives":
        target = f"target >= 500 req/s: {'met' if result['rps'] >= 500 else 'MISSED'}"
    else:
        ok = (
            result["p99_ms"] <= args.budget_ms + 50
            and set(result["statuses"]) == {200}
            and not result["transport_errors"]
        )
        target = f"target p99 <= {args.budget_ms + 50:g} ms, no errors: {'met' if ok else 'MISSED'}"
    return (
        f"{label:36s} {result['rps']:7.1f} req/s  p50 {result['p50_ms']:6.1f} ms  p99 {result['p99_ms']:6.1f} ms"
        f"  max {result['max_ms']:6.1f} ms  client cpu {100 * result['client_cpu']:3.0f}%  statuses "
        f"{result['statuses']}  errors {result['transport_errors']}  {result['terminations'] or ''}  [{target}]"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="load time per case [s]")
    parser.add_argument("--clients", type=int, default=20, help="concurrent clients")
    parser.add_argument("--workers", type=int, default=2, help="planner worker processes")
    parser.add_argument("--budget-ms", type=float, default=50.0, help="planner budget of /v1/fail-safe [ms]")
    parser.add_argument("--scenario", default="stopped-car-ahead", help="library scenario for /v1/fail-safe")
    parser.add_argument("--client", choices=["raw", "httpx"], default="raw", help="load generator (see above)")
    parser.add_argument("--repeat", type=int, default=1, help="runs of every case; medians are reported")
    parser.add_argument(
        "--cases",
        default="primitives,validate,novalidate",
        help="comma-separated subset of primitives, validate, novalidate",
    )
    parser.add_argument(
        "--baseline", type=Path, default=None, help="another checkout to serve and measure alternately in the same run"
    )
    args = parser.parse_args(argv)
    scenario = json.loads((REPO / "scenarios" / "library" / f"{args.scenario}.json").read_text())
    all_cases = {
        "primitives": ("/v1/primitives", PRIMITIVE),
        "validate": ("/v1/fail-safe", {**scenario, "options": {"budget_ms": args.budget_ms}}),
        "novalidate": ("/v1/fail-safe", {**scenario, "options": {"budget_ms": args.budget_ms, "validate": False}}),
    }
    cases = {name: all_cases[name] for name in args.cases.split(",")}
    servers = {"this": REPO} if args.baseline is None else {"baseline": args.baseline.resolve(), "this": REPO}
    print(
        f"{args.workers} workers, {os.cpu_count()} CPUs, {args.clients} clients ({args.client}), "
        f"{args.seconds:g} s per case, {args.repeat} run(s), scenario {args.scenario}, budget {args.budget_ms:g} ms, "
        f"load average {os.getloadavg()[0]:.1f}"
    )
    results: dict[tuple[str, str], list[dict]] = {}
    for run in range(args.repeat):
        for server, repo in servers.items():
            with running_server({"FAILSAFE_API_KEY": ""}, workers=args.workers, cwd=repo) as base:
                for name, (path, body) in cases.items():
                    result = run_case(base, path, body, args)
                    results.setdefault((server, name), []).append(result)
                    if args.repeat > 1:
                        print(f"  run {run + 1} {server:8s} " + _line(name, result, args), flush=True)
    print(f"medians of {args.repeat} run(s):" if args.repeat > 1 else "results:")
    for (server, name), runs in results.items():
        merged = {
            key: statistics.median(r[key] for r in runs) for key in ("rps", "p50_ms", "p99_ms", "max_ms", "client_cpu")
        }
        statuses: dict[int, int] = {}
        terminations: dict[str, int] = {}
        for r in runs:
            for code, n in r["statuses"].items():
                statuses[code] = statuses.get(code, 0) + n
            for key, n in r["terminations"].items():
                terminations[key] = terminations.get(key, 0) + n
        merged.update(
            path=runs[0]["path"],
            statuses=statuses,
            terminations=terminations,
            transport_errors=sum(r["transport_errors"] for r in runs),
        )
        label = f"{server}: {name}" if len(servers) > 1 else name
        print(_line(label, merged, args), flush=True)


if __name__ == "__main__":
    main()
