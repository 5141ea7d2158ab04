"""``failsafe generate``: write a seeded set of random scenarios as JSON files."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from scenarios import ScenarioError, generate_scenarios, save_scenario

from .app import app, fail


@app.command("generate")
def generate(
    seed: Annotated[int, typer.Option("--seed", help="Random seed; same seed, same files.")] = 0,
    count: Annotated[int, typer.Option("--count", help="Number of scenarios to write.")] = 10,
    out: Annotated[Path, typer.Option("--out", help="Output directory (created).")] = Path("generated"),
    density: Annotated[float, typer.Option("--density", help="Mean obstacles per 100 m of road.")] = 3.0,
    speed_min: Annotated[float, typer.Option("--speed-min", help="Smallest ego start speed (m/s).")] = 5.0,
    speed_max: Annotated[float, typer.Option("--speed-max", help="Largest ego start speed (m/s).")] = 30.0,
    moving_fraction: Annotated[float, typer.Option("--moving-fraction", help="Share of moving obstacles, 0..1.")] = 0.5,
) -> None:
    """Generate COUNT random scenarios (roads, static and moving obstacles) into OUT/gen-00000.json, ..."""
    try:
        scenarios = generate_scenarios(
            seed, count, density=density, speed_range=(speed_min, speed_max), moving_fraction=moving_fraction
        )
    except ScenarioError as error:
        # Name the command-line option rather than the Python parameter.
        message = str(error).replace("speed range", "--speed-min/--speed-max", 1)
        for name in ("seed", "count", "density", "moving_fraction"):
            if message.startswith(name):
                message = "--" + name.replace("_", "-") + message[len(name) :]
        fail(message)
    if out.exists() and not out.is_dir():
        fail(f"--out {out} exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
        for index, scenario in enumerate(scenarios):
            save_scenario(scenario, out / f"gen-{index:05d}.json")
    except OSError as error:
        fail(f"cannot write to {out}: {error.strerror}")
    typer.echo(f"wrote {len(scenarios)} scenario(s) to {out}")
