"""``failsafe batch PATH...``: evaluate the planner over many scenarios, with numbers and pictures.

Runs :func:`evaluation.batch.evaluate` (local process pool by default, Dask with ``--backend dask``), shows a
progress bar, prints the summary table and writes into ``--out DIR``: ``results.jsonl`` (streamed, one line
per scenario), ``results.csv``, ``summary.md`` and ``plots/``:

- ``plots/planning_time_hist.png``: the planning-time distribution by outcome, median and p95 marked;
- ``plots/success_by_class.png``: outcome shares per scenario class (see ``summary.md`` for what a class is);
- ``plots/failures/NNN-<name>.png``: :func:`pictures.plot_plan` of failed scenarios
  (impact_minimized, no_solution, or a plan that failed the ST validation), at most ``--max-failure-plots``.

Exit status: 0 when every scenario has a row (error rows included), 2 for bad options, 130 when interrupted
(rerun with ``--resume`` to finish).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from evaluation.batch import (
    BatchConfig,
    BatchConfigError,
    BatchInputError,
    BatchResults,
    ResultsFileError,
    SchedulerError,
    WorkerStartupError,
    evaluate,
)
from evaluation.report import write_report
from pictures import require_matplotlib, write_batch_plots
from planner import PlanOptionsError
from primitives import import_extra

from .app import app, check_output_dir, fail


def _parse_options(values: list[str]) -> dict:
    """``KEY=VALUE`` pairs; VALUE is JSON (``200``, ``true``, ``[-1, -0.5]``) or else a plain string."""
    options = {}
    for text in values:
        key, sep, raw = text.partition("=")
        if not sep or not key.strip():
            fail(f"--option must look like KEY=VALUE, got {text!r}")
        try:
            options[key.strip()] = json.loads(raw)
        except json.JSONDecodeError:
            options[key.strip()] = raw
    return options


@app.command("batch")
def batch_command(
    paths: Annotated[list[Path], typer.Argument(help="scenario files (.json, CommonRoad .xml) or folders of them")],
    backend: Annotated[
        str | None, typer.Option(help="local (process pool) or dask (default: local; dask when --scheduler is given)")
    ] = None,
    workers: Annotated[int | None, typer.Option(help="worker processes (default: the CPU count)")] = None,
    scheduler: Annotated[str | None, typer.Option(help="existing Dask scheduler, tcp://HOST:PORT")] = None,
    out: Annotated[Path, typer.Option(help="output directory")] = Path("batch-out"),
    resume: Annotated[bool, typer.Option("--resume", help="finish the run already in --out")] = False,
    budget_ms: Annotated[float, typer.Option(help="planner time budget per scenario, ms")] = 100.0,
    planner: Annotated[str, typer.Option(help="search backend: tree or ompl")] = "tree",
    seed: Annotated[int, typer.Option(help="planner seed")] = 0,
    max_expansions: Annotated[int | None, typer.Option(help="deterministic node limit of the tree search")] = None,
    option: Annotated[
        list[str] | None, typer.Option(help="further planner option KEY=VALUE (JSON value); repeatable")
    ] = None,
    plots: Annotated[bool, typer.Option(help="draw plots/ (matplotlib)")] = True,
    max_failure_plots: Annotated[int, typer.Option(help="at most this many per-scenario failure plots")] = 20,
    progress: Annotated[bool, typer.Option(help="show a progress bar on stderr")] = True,
) -> None:
    """Plan every scenario under PATH... and report success rates, planning times and failures."""
    if backend is None:
        backend = "dask" if scheduler is not None else "local"
    if backend not in ("local", "dask"):
        fail(f"--backend must be 'local' or 'dask', got {backend!r}")
    if scheduler is not None and backend != "dask":
        fail("--scheduler needs --backend dask")
    if backend == "dask":  # before the progress bar: a missing extra is said at once, in one line
        import_extra("distributed", "dask", "the Dask backend")
    if scheduler is not None and workers is not None:
        fail("--workers sizes the local pool or a LocalCluster; an existing cluster (--scheduler) has its own")
    if workers is not None and workers < 1:
        fail(f"--workers must be >= 1, got {workers}")
    if planner not in ("tree", "ompl"):
        fail(f"--planner must be 'tree' or 'ompl', got {planner!r}")
    if max_failure_plots < 0:
        fail(f"--max-failure-plots must be >= 0, got {max_failure_plots}")
    if plots:  # before the run, not after it
        require_matplotlib("failsafe batch's plots (--no-plots goes without them)")
    plan_options = _parse_options(option or [])
    if max_expansions is not None:
        plan_options["max_expansions"] = max_expansions
    if out.exists() and not out.is_dir():
        fail(f"--out {out} exists and is not a directory")
    check_output_dir(out, "--out")
    try:
        config = BatchConfig(
            backend=backend,
            workers=workers,
            scheduler=scheduler,
            budget_ms=budget_ms,
            planner=planner,
            seed=seed,
            resume=resume,
            plan_options=plan_options,
        )
    except (BatchConfigError, PlanOptionsError) as error:
        fail(_cli_names(str(error)))
    try:
        results = evaluate(paths, config, out_dir=out, progress=progress)
    except (BatchInputError, ResultsFileError) as error:
        fail(str(error).replace("resume it", "pass --resume to finish it").replace("another output", "another --out"))
    except (WorkerStartupError, SchedulerError) as error:
        fail(str(error))
    except KeyboardInterrupt:
        typer.echo(f"interrupted; the finished rows are in {out / 'results.jsonl'}: rerun with --resume", err=True)
        raise typer.Exit(code=130) from None
    written: list[str] = []
    if plots:
        written = write_batch_plots(results, out, max_failure_plots=max_failure_plots)
        write_report(
            results.summary, [r.to_dict() for r in results.rows], out, settings=results.settings, plots=written
        )
    print_summary(results)
    if resume:
        typer.echo(
            f"resumed: {results.settings['resumed_rows']} row(s) from the earlier run, "
            f"{results.summary.scenarios_run} planned now",
            err=True,
        )
    typer.echo(
        f"wrote {out}/results.jsonl, results.csv, summary.md" + (f" and {len(written)} plot(s)" if written else ""),
        err=True,
    )


def _cli_names(message: str) -> str:
    for name in ("budget_ms", "max_expansions", "workers", "scheduler", "planner", "seed", "backend"):
        if message.startswith(name):
            return "--" + name.replace("_", "-") + message[len(name) :]
    return message


def print_summary(results: BatchResults) -> None:
    """Print the summary table (and outcome by class) on stdout."""
    from rich.console import Console
    from rich.table import Table

    console = Console()
    table = Table(title="batch summary")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for metric, value in results.summary.table():
        table.add_row(metric, value)
    console.print(table)
    if len(results.summary.by_class) > 1:
        by_class = Table(title="by scenario class")
        for column in ("class", "scenarios", "success rate", "impact_minimized", "no_solution", "errors"):
            by_class.add_column(column, justify="left" if column == "class" else "right")
        for name, c in results.summary.by_class.items():
            by_class.add_row(
                name,
                str(c.count),
                f"{100 * c.success_rate:.1f} %",
                str(c.impact_minimized),
                str(c.no_solution),
                str(c.errors),
            )
        console.print(by_class)
