"""The pictures of a batch run: the planning-time histogram, outcomes by scenario class, the failures' plans."""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from scenarios import ScenarioError, load_scenario

from .figure import STATUS_COLORS, new_figure, require_matplotlib, save
from .plan import plot_plan

if TYPE_CHECKING:  # evaluation sits above pictures in the import graph: the results are taken as they are
    from evaluation import BatchResults

FEATURE = "the batch plots"


def write_batch_plots(results: BatchResults, out_dir: Path | str, *, max_failure_plots: int = 20) -> list[str]:
    """Draw the pictures of a batch into ``out_dir/plots``; return their paths relative to ``out_dir``.

    Parameters
    ----------
    results : evaluation.BatchResults
        The batch (its rows, summary and settings; in-memory scenarios are drawn from ``results.scenarios``,
        files are loaded again).
    out_dir : path
        The batch's output directory.
    max_failure_plots : int
        At most this many per-scenario pictures of failures (impact_minimized, no_solution, failed validation).

    Returns
    -------
    list of str
        ``plots/planning_time_hist.png``, ``plots/success_by_class.png`` and ``plots/failures/NNNN-<name>.png``.

    Raises
    ------
    primitives.MissingExtraError
        Without matplotlib (the ``plot`` extra).
    """
    require_matplotlib(FEATURE)
    plots_dir = Path(out_dir) / "plots"
    plots_dir.mkdir(parents=True, exist_ok=True)
    written = [
        _time_histogram(results, plots_dir / "planning_time_hist.png"),
        _class_bars(results, plots_dir / "success_by_class.png"),
    ]
    written += _failure_plots(results, plots_dir / "failures", max_failure_plots)
    return [str(Path(p).relative_to(out_dir)) for p in written if p is not None]


def _time_histogram(results: BatchResults, path: Path) -> Path:
    """Return the planning-time distribution by outcome, median, p95 and the budget marked."""
    fig = new_figure(FEATURE, figsize=(8, 4.5), dpi=110)
    ax = fig.subplots()
    planned = [r for r in results.rows if not r.is_error and r.plan_ms is not None]
    times = np.array([r.plan_ms for r in planned], float)
    if times.size:
        bins = np.linspace(0.0, max(float(times.max()) * 1.02, 1.0), 40)
        groups = [
            (s, np.array([r.plan_ms for r in planned if r.status == s], float))
            for s in ("collision_free", "impact_minimized", "no_solution")
        ]
        groups = [(s, t) for s, t in groups if t.size]
        ax.hist(
            [t for _, t in groups],
            bins=bins,
            stacked=True,
            label=[s for s, _ in groups],
            color=[STATUS_COLORS[s] for s, _ in groups],
        )
        summary = results.summary
        for value, label, style in ((summary.plan_ms_median, "median", "--"), (summary.plan_ms_p95, "p95", ":")):
            ax.axvline(value, color="k", ls=style, lw=1, label=f"{label} {value:.1f} ms")
        budget = results.settings.get("budget_ms")
        if budget:
            ax.axvline(budget, color="tab:red", lw=1, alpha=0.6, label=f"budget {budget:g} ms")
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no planned scenarios", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("planning time per scenario [ms] (wall clock of plan() in the worker)")
    ax.set_ylabel("scenarios")
    ax.set_title(f"planning time, {times.size} planned scenario(s)", fontsize=10)
    ax.grid(alpha=0.3)
    save(fig, path)
    return path


def _class_bars(results: BatchResults, path: Path) -> Path:
    """Outcome shares per scenario class, the success rate beside each bar."""
    classes = results.summary.by_class
    names = list(classes)
    fig = new_figure(FEATURE, figsize=(8, 1.6 + 0.45 * max(1, len(names))), dpi=110)
    ax = fig.subplots()
    left = np.zeros(len(names))
    for status, attribute in (
        ("collision_free", "collision_free"),
        ("impact_minimized", "impact_minimized"),
        ("no_solution", "no_solution"),
        ("error", "errors"),
    ):
        share = np.array([getattr(classes[n], attribute) / classes[n].count for n in names], float)
        ax.barh(names, share, left=left, color=STATUS_COLORS[status], label=status)
        left += share
    for i, name in enumerate(names):
        c = classes[name]
        ax.text(1.01, i, f"{100 * c.success_rate:.0f} % of {c.count}", va="center", fontsize=8)
    ax.set_xlim(0, 1.18)
    ax.set_xlabel("share of scenarios (success rate = collision_free share)")
    ax.invert_yaxis()
    ax.legend(
        fontsize=7,
        loc="lower center",
        bbox_to_anchor=(0.5, 1.0),
        ncols=4,
        frameon=False,
        title="outcome by scenario class",
        title_fontsize=9,
    )
    save(fig, path)
    return path


def _failure_plots(results: BatchResults, folder: Path, limit: int) -> list[Path]:
    """:func:`~pictures.plot_plan` of the first ``limit`` failures (a file that no longer loads is left out)."""
    written = []
    for row in results.failures[:limit]:
        scenario = results.scenarios.get(row.id)
        if scenario is None and row.source:
            try:
                scenario = load_scenario(row.source)
            except (ScenarioError, OSError):
                continue
        if scenario is None:
            continue
        folder.mkdir(parents=True, exist_ok=True)
        name = re.sub(r"[^A-Za-z0-9_.-]+", "_", row.name or Path(row.id).stem)[:80]
        path = folder / f"{row.index:04d}-{name}.png"
        plot_plan(scenario, row.plan_result(), path)
        written.append(path)
    return written
