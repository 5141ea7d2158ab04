"""``failsafe primitives``: Extended-Model primitives from one start, printed and plotted."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer

from pictures import plot_primitive_fan, require_matplotlib
from primitives import (
    PRESET_NAMES,
    InadmissibleStartError,
    PrimitiveError,
    State,
    VehicleParams,
    extended_primitive,
)

from .app import app, fail


def _fan(start: State, params: VehicleParams, b_values: list[float], chords: int | None, t_rule: str | None):
    """Primitives for every (b, s) that is admissible from ``start``; skipped ones are reported, not hidden."""
    fan, skipped = [], []
    for b in b_values:
        for s in (1,) if b == -1.0 else (1, -1):
            try:
                fan.append(extended_primitive(start, params, b, s, chords=chords, t_rule=t_rule))
            except InadmissibleStartError as error:
                skipped.append(f"b={b:g} s={s:+d}: {error}")
    return fan, skipped


def _run(
    vehicle: str,
    v0: float,
    yaw_rate: float,
    b_values: list[float],
    chords: int | None,
    t_rule: str | None,
    plot: Path | None,
    as_json: bool,
) -> None:
    if vehicle not in PRESET_NAMES:
        fail(f"--vehicle must be one of {', '.join(PRESET_NAMES)}, got {vehicle!r}")
    if not v0 > 0.0:
        fail(f"--v0 must be > 0 m/s, got {v0!r}")
    if plot is not None:
        require_matplotlib("--plot")
    try:
        params = VehicleParams.preset(vehicle)
        start = State(0.0, 0.0, 0.0, v0, yaw_rate)
        t_rule = t_rule or ("exact" if chords is None else "chord")
        fan, skipped = _fan(start, params, b_values, chords, t_rule)
    except PrimitiveError as error:
        fail(str(error))
    if as_json:
        json.dump(
            [
                {
                    "b": p.b,
                    "s": p.s,
                    "kind": p.kind,
                    "t_stop": p.t_stop,
                    "segments": [list(seg) for seg in p.segments],
                    "stop_state": dict(
                        zip(("x", "y", "psi", "v", "yaw_rate"), p.stop_state.as_array().tolist(), strict=True)
                    ),
                }
                for p in fan
            ],
            sys.stdout,
            indent=2,
        )
        sys.stdout.write("\n")
    else:
        rule = f"chord, chords = {chords or 1}" if t_rule == "chord" else t_rule
        typer.echo(f"{vehicle}: v0 = {v0:g} m/s, yaw rate = {yaw_rate:g} rad/s, T rule = {rule}")
        typer.echo(
            f"{'b':>6} {'s':>3} {'type':>8} {'segments':>9} {'t_stop [s]':>10} {'x_stop [m]':>10} "
            f"{'y_stop [m]':>10} {'psi_stop [rad]':>14}"
        )
        for p in fan:
            stop = p.stop_state
            names = "".join(name for name, _, _ in p.segments)
            typer.echo(
                f"{p.b:6.2f} {p.s:+3d} {p.kind:>8} {names:>9} {p.t_stop:10.3f} {stop.x:10.3f} "
                f"{stop.y:10.3f} {stop.psi:14.4f}"
            )
    for line in skipped:
        typer.echo(f"skipped (inadmissible start): {line}", err=True)
    if plot is not None:
        plot_primitive_fan(plot, start, params, fan)
        typer.echo(f"wrote {plot}", err=True)


def _parse_b(text: str) -> list[float]:
    try:
        values = [float(item) for item in text.split(",") if item.strip()]
    except ValueError:
        fail(f"--b must be a comma-separated list of numbers in [-1, 0), got {text!r}")
    if not values:
        fail("--b must name at least one braking factor")
    return values


@app.command("primitives")
def primitives_command(
    vehicle: str = typer.Option("bmw_320i", help=f"vehicle preset: {', '.join(PRESET_NAMES)}"),
    v0: float = typer.Option(16.0, help="start speed (m/s)"),
    yaw_rate: float = typer.Option(0.0, help="start yaw rate (rad/s), positive = left"),
    b: str = typer.Option("-1,-0.9,-0.8,-0.7,-0.6,-0.5,-0.4,-0.3,-0.2", help="braking factors in [-1, 0)"),
    t_rule: str | None = typer.Option(
        None, help="T stretches: exact (default, keeps the steering-rate limit) or chord (the paper's linearization)"
    ),
    chords: int | None = typer.Option(None, help="chords per T stretch part under --t-rule chord (1 = the paper's)"),
    plot: Path | None = typer.Option(None, help="write a PNG of the primitives and the braking area"),
    as_json: bool = typer.Option(False, "--json", help="print JSON instead of a table"),
) -> None:
    """Extended-Model primitives to the stop for a fan of braking factors, both steering directions."""
    _run(vehicle, v0, yaw_rate, _parse_b(b), chords, t_rule, plot, as_json)
