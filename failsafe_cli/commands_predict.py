"""``failsafe predict SCENARIO``: set-based occupancies of the other road users (docs/prediction.md)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import typer

from primitives import FailsafeError, import_extra
from scenarios import load_scenario, predict_occupancy

from .app import app, fail


@app.command("predict")
def predict_command(
    scenario: Path = typer.Argument(..., help="scenario file: our JSON format or CommonRoad XML"),
    horizon: float = typer.Option(5.0, help="prediction horizon (s)"),
    dt: float = typer.Option(0.1, help="interval length (s)"),
    assumptions: str = typer.Option(
        "", help='overrides as JSON: {"v_max": 40} for every obstacle or {"car": {"a_max": 6}} per type'
    ),
    out: str = typer.Option("-", help="where to write the occupancy JSON ('-' = stdout)"),
    plot: Path = typer.Option(None, help="also draw the occupancies (colour by time) into this PNG"),
) -> None:
    """Predict where every obstacle of SCENARIO can be within the horizon under the stated assumptions.

    Prints the occupancy JSON (GeoJSON geometries per interval, every assumption with its value) and a one-line
    summary on stderr; exit status 2 for bad input.
    """
    try:
        overrides = json.loads(assumptions) if assumptions else None
    except json.JSONDecodeError as error:
        fail(f"--assumptions is not JSON: {error}")
    try:
        loaded = load_scenario(scenario)
        prediction = predict_occupancy(loaded, horizon, dt, assumptions=overrides)
    except (FailsafeError, OSError) as error:
        fail(str(error))
    if plot is not None:
        try:
            _plot(loaded, prediction, plot)
        except FailsafeError as error:
            fail(str(error))
    text = json.dumps(prediction.to_dict(), allow_nan=False)
    if out == "-":
        sys.stdout.write(text + "\n")
    else:
        Path(out).write_text(text + "\n")
    moving = sum(not o.static for o in prediction.obstacles)
    typer.echo(f"{loaded.name}: {len(prediction.obstacles)} obstacles ({moving} moving) over {horizon:g} s", err=True)


def _plot(scenario, prediction, path: Path) -> None:
    """Draw the road, the occupancies (later intervals lighter) and the ego start into a PNG."""
    import_extra("matplotlib", "plot", "failsafe predict --plot")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(10, 8))
    if scenario.road is not None:
        for part in getattr(scenario.road.geometry, "geoms", [scenario.road.geometry]):
            axes.fill(*part.exterior.xy, color="0.9", zorder=0)
    colours = plt.get_cmap("viridis")
    for occupancy in prediction.obstacles:
        count = len(occupancy.geometries)
        for k in range(count - 1, -1, -1):
            geometry = occupancy.geometries[k]
            for part in getattr(geometry, "geoms", [geometry]):
                if not part.is_empty:
                    axes.fill(*part.exterior.xy, color=colours(k / max(count - 1, 1)), alpha=0.25, lw=0)
    state = scenario.initial_state
    axes.plot([state.x], [state.y], "r^", label="ego start")
    axes.set_aspect("equal")
    axes.set_title(f"{scenario.name}: occupancies over {prediction.horizon_s:g} s (colour: interval start)")
    bounds = np.array([g.bounds for o in prediction.obstacles for g in o.geometries if not g.is_empty])
    if len(bounds):
        axes.set_xlim(bounds[:, 0].min() - 5, bounds[:, 2].max() + 5)
        axes.set_ylim(bounds[:, 1].min() - 5, bounds[:, 3].max() + 5)
    figure.savefig(path, dpi=100)
    plt.close(figure)
