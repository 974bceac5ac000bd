"""Turns learning runs into the paper's Table II layout, summary.json and the learning figures;
for one station run (apps/run_task.py) also its learning curve, tracking and per-iteration CSV."""

from __future__ import annotations

import csv
import math
import platform
from collections.abc import Mapping, Sequence
from importlib import metadata
from pathlib import Path

import numpy as np

from station.experiment import JobResult
from station.metrics import (
    PAPER_VS_ADMITTANCE,
    PAPER_VS_CFDL_MFAC,
    SIGNALS,
    iterations_to_level,
    mdr,
    mean_improvement,
)
from station.tasks import Task
from systems.learners.registry import LABELS

PAPER_COLUMNS = (
    ("admittance", "paper admittance RMSE"),
    ("cfdl_mfac", "paper CFDL-MFAC RMSE"),
    ("cfdl_mfac_mdr", "paper CFDL-MFAC MDR"),
    ("ilc_mbk", "paper ILC-MBK RMSE"),
    ("ilc_mbk_mdr", "paper ILC-MBK MDR"),
)


def by_task(results: Sequence[JobResult]) -> dict[str, dict[str, JobResult]]:
    grouped: dict[str, dict[str, JobResult]] = {}
    for result in results:
        grouped.setdefault(result.task, {})[result.method] = result
    return grouped


def final_rmse(result: JobResult) -> dict[str, float]:
    """The last iteration's RMSE; on a run a fault ended, the last one not aborted."""
    kept = [k for k in range(len(result.rmse["position"])) if k not in result.aborted]
    return {s: (result.rmse[s][kept[-1]] if kept else math.nan) for s in SIGNALS}


#: The baselines every method is compared with, and the key of that comparison in summary.json.
BASELINES = (
    ("admittance", "vs_admittance"),
    ("cfdl_mfac", "vs_cfdl_mfac"),
    ("admittance_tuned", "vs_admittance_tuned"),
    ("cfdl_mfac_tuned", "vs_cfdl_mfac_tuned"),
)


def _finals(grouped: Mapping[str, Mapping[str, JobResult]], method: str) -> dict | None:
    if any(method not in runs or runs[method].diverged for runs in grouped.values()):
        return None
    return {task: final_rmse(runs[method]) for task, runs in grouped.items()}


def versions() -> dict[str, str]:
    """The versions a run was made with (summary.json's "versions")."""
    versions = {"python": platform.python_version()}
    for package in ("drake", "numpy", "scipy"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = "unknown"
    return versions


def summarise(
    results: Sequence[JobResult], fidelity: str, iterations: int, control_period_s: float
) -> dict:
    """The summary.json document (schema in docs/reproduce.md)."""
    grouped = by_task(results)
    methods = list(dict.fromkeys(r.method for r in results))
    admittance = _finals(grouped, "admittance")
    cfdl = _finals(grouped, "cfdl_mfac")
    summary: dict = {
        "fidelity": fidelity,
        "iterations": iterations,
        "control_period": control_period_s,
        "tasks": {},
        "improvement": {},
        "iterations_to_paper_level": {},
        "paper": {"vs_admittance": PAPER_VS_ADMITTANCE, "vs_cfdl_mfac": PAPER_VS_CFDL_MFAC},
        "versions": versions(),
    }
    for task, runs in grouped.items():
        summary["tasks"][task] = {
            method: {
                "rmse": run.rmse,
                "final": final_rmse(run),
                "mdr": {s: mdr(run.rmse[s]) for s in SIGNALS},
                "diverged": run.diverged,
                "diverged_at": run.diverged_at,
                "aborted": run.aborted,
                # 1-based, as the tables print them (RunResult.oscillating).
                "oscillating_trials": [k + 1 for k in run.oscillating],
                "first_trial_ratio_max": {
                    # None without a finite RMSE (no trial, or only an aborted one).
                    s: (float(np.nanmax(run.rmse[s])) / run.rmse[s][0])
                    if np.isfinite(run.rmse[s]).any()
                    else None
                    for s in SIGNALS
                },
                "learner": run.learner,
                # Station runs: the switch events of every iteration (episode_recording.py).
                **({"switch_events": run.switch_events} if fidelity == "station" else {}),
            }
            for method, run in runs.items()
        }
    baselines = {key: _finals(grouped, baseline) for baseline, key in BASELINES}
    for method in methods:
        finals = _finals(grouped, method)
        summary["improvement"][method] = {
            key: mean_improvement(finals, baseline) if finals and baseline else None
            for key, baseline in baselines.items()
            # a tuned baseline's columns only where it ran
            if key in ("vs_admittance", "vs_cfdl_mfac") or baseline
        }
        curves = {task: runs[method].rmse for task, runs in grouped.items() if method in runs}
        level = None
        if admittance and cfdl and finals:
            level = iterations_to_level(curves, admittance, cfdl)
        summary["iterations_to_paper_level"][method] = level
    return summary


def _fmt(value: float | None) -> str:
    if value is None or not math.isfinite(value):
        return "—"
    return f"{value:.3e}"


def table_rows(summary: dict, tasks: Mapping[str, Task]) -> tuple[list[str], list[list[str]]]:
    """Header and rows of Table II: per task and signal, each method's RMSE and MDR, the paper's."""
    methods = list(summary["improvement"])
    header = ["task", "signal"]
    for method in methods:
        header.append(f"{LABELS.get(method, method)} RMSE")
        if method != "admittance":
            header.append(f"{LABELS.get(method, method)} MDR")
    header += [label for _, label in PAPER_COLUMNS]
    rows = []
    for task, runs in summary["tasks"].items():
        for signal in SIGNALS:
            unit = (
                tasks[task].axis.force_unit if signal == "force" else tasks[task].axis.position_unit
            )
            row = [task, f"{signal} ({unit})"]
            for method in methods:
                run = runs.get(method)
                diverged = run is not None and run["diverged"]
                row.append("diverged" if diverged else _fmt(run and run["final"][signal]))
                if method != "admittance":
                    row.append(_fmt(run and run["mdr"][signal]))
            paper = tasks[task].paper_table2
            for key, _ in PAPER_COLUMNS:
                row.append(_fmt(getattr(paper[key], signal)) if key in paper else "—")
            rows.append(row)
    return header, rows


def _pct(value: float | None) -> str:
    return "—" if value is None else f"{100.0 * value:.2f} %"


def write_tables(summary: dict, tasks: Mapping[str, Task], directory: Path) -> None:
    header, rows = table_rows(summary, tasks)
    with (directory / "table.csv").open("w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(header)
        writer.writerows(rows)
    lines = [
        f"# Table II layout — fidelity {summary['fidelity']}, {summary['iterations']} iterations,"
        f" Δt = {summary['control_period']} s",
        "",
        "RMSE at the last iteration; MDR = largest single-iteration RMSE drop.",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    lines += [
        "",
        "Mean improvement (mean over tasks × {position, force} of 1 − RMSE_method / RMSE_baseline"
        " at the last iteration, as the paper computes it):",
        "",
    ]
    keys = list(next(iter(summary["improvement"].values()), {}))
    names = [dict((k, LABELS[b]) for b, k in BASELINES)[key] for key in keys]
    lines += [
        "| method | "
        + " | ".join(f"vs {name}" for name in names)
        + " | first iteration at the paper's level |",
        "|---|" + "---|" * (len(keys) + 1),
        f"| paper's ILC-MBK (reported) | {_pct(PAPER_VS_ADMITTANCE)} | {_pct(PAPER_VS_CFDL_MFAC)}"
        + " | —" * (len(keys) - 2)
        + " | 750 |",
    ]
    for method, gain in summary["improvement"].items():
        level = summary["iterations_to_paper_level"][method]
        diverged = [
            f"{task} at iteration {runs[method]['diverged_at'] + 1}"
            for task, runs in summary["tasks"].items()
            if method in runs and runs[method]["diverged"]
        ]
        reached = "diverged: " + ", ".join(diverged) if diverged else level or "not reached"
        gains = " | ".join(_pct(gain.get(key)) for key in keys)
        lines.append(f"| {LABELS.get(method, method)} | {gains} | {reached} |")
    (directory / "table.md").write_text("\n".join(lines) + "\n")


def subplots(rows: int, columns: int, figsize: tuple[float, float]):
    """A figure and its axes, off pyplot (no GUI, nothing global to close); matplotlib is
    imported on the first figure, not with this module, so that the apps start faster."""
    from matplotlib.figure import Figure

    figure = Figure(figsize=figsize)
    return figure, figure.subplots(rows, columns)


def plot_task(task: Task, runs: Mapping[str, JobResult], path: Path) -> None:
    """RMSE vs iteration (log) for every method, and force-position tracking, first/last trial."""
    figure, axes = subplots(2, 2, figsize=(12, 8))
    for column, signal in enumerate(SIGNALS):
        axis = axes[0, column]
        for method, run in runs.items():
            values = run.rmse[signal]
            label = LABELS.get(method, method) + (" (diverged)" if run.diverged else "")
            axis.semilogy(np.arange(1, len(values) + 1), values, label=label)
        unit = task.axis.force_unit if signal == "force" else task.axis.position_unit
        axis.set_title(f"{task.name}: {signal} RMSE ({unit})")
        axis.set_xlabel("iteration")
        axis.grid(True, which="both", alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    shown = [m for m in ("sg_ilc", "ilc_mbk") if m in runs] or list(runs)[:2]
    for column, method in enumerate(shown[:2]):
        axis = axes[1, column]
        run = runs[method]
        for name, style in (("first", ":"), ("last", "-")):
            signals = getattr(run, name)
            if signals:
                measured = np.array(signals["measured"])
                axis.plot(measured[:, 1], measured[:, 2], style, label=f"{name} trial")
        reference = np.array((run.first or run.last)["reference"])
        axis.plot(reference[:, 1], reference[:, 2], "k--", lw=1, label="reference")
        axis.set_title(f"{LABELS.get(method, method)}: force vs position")
        axis.set_xlabel(f"x ({task.axis.position_unit})")
        axis.set_ylabel(f"f ({task.axis.force_unit})")
        axis.legend(fontsize=7)
        axis.grid(True, alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=110)


# --------------------------------------------------------------------------------------------
# One station run (apps/run_task.py): its learning curve, its tracking and its metrics table
# --------------------------------------------------------------------------------------------


def plot_learning_curve(task: Task, run: JobResult, path: Path) -> None:
    """Position and force RMSE per iteration (log scale) of one run."""
    figure, axes = subplots(1, 2, figsize=(10, 4))
    label = LABELS.get(run.method, run.method) + (" (diverged)" if run.diverged else "")
    for axis, signal in zip(axes, SIGNALS, strict=True):
        values = run.rmse[signal]
        axis.semilogy(np.arange(1, len(values) + 1), values, "o-", ms=3, label=label)
        for k in run.aborted:
            axis.axvline(k + 1, color="r", lw=0.8, alpha=0.5)
        for i, k in enumerate(run.disturbed):
            label = "disturbed: not learned from" if i == 0 else None
            axis.axvline(k + 1, color="orange", lw=0.8, alpha=0.5, ls="--", label=label)
        unit = task.axis.force_unit if signal == "force" else task.axis.position_unit
        axis.set_title(f"{task.name}: {signal} RMSE ({unit})")
        axis.set_xlabel("iteration")
        axis.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=110)


def plot_tracking(task: Task, run: JobResult, path: Path) -> None:
    """x(t), f(t) and f(x) of the first and the last trial against the reference."""
    figure, axes = subplots(1, 3, figsize=(15, 4))
    units = (task.axis.position_unit, task.axis.force_unit)
    reference = None
    for name, style in (("first", ":"), ("last", "-")):
        signals = getattr(run, name)
        if not signals:
            continue
        t = np.array(signals["t_s"])
        measured = np.array(signals["measured"])
        reference = np.array(signals["reference"])
        axes[0].plot(t, measured[:, 1], style, label=f"{name} trial")
        axes[1].plot(t, measured[:, 2], style, label=f"{name} trial")
        axes[2].plot(measured[:, 1], measured[:, 2], style, label=f"{name} trial")
    if reference is not None:
        axes[0].plot(t, reference[:, 1], "k--", lw=1, label="reference")
        axes[1].plot(t, reference[:, 2], "k--", lw=1, label="reference")
        axes[2].plot(reference[:, 1], reference[:, 2], "k--", lw=1, label="reference")
    for axis, (title, xlabel) in zip(
        axes,
        ((f"x ({units[0]})", "t (s)"), (f"f ({units[1]})", "t (s)"),
         (f"f ({units[1]}) vs x", f"x ({units[0]})")),
        strict=True,
    ):  # fmt: skip
        axis.set_title(f"{task.name}, {LABELS.get(run.method, run.method)}: {title}")
        axis.set_xlabel(xlabel)
        axis.grid(True, alpha=0.3)
        axis.legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(path, dpi=110)


METRICS_COLUMNS = ("iteration", "rmse_position", "rmse_force", "aborted", "disturbed",
                   "oscillating", "wall_s", "switch_events")  # fmt: skip


def write_metrics_csv(run: JobResult, wall_s: Sequence[float], path: Path) -> None:
    """One row per iteration: RMSE, whether it faulted, was disturbed (not learned from) or grew
    an oscillation into its end (its loop unstable), its wall time, its switch events."""
    with path.open("w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(METRICS_COLUMNS)
        for k, (position, force) in enumerate(zip(*(run.rmse[s] for s in SIGNALS), strict=True)):
            events = run.switch_events[k] if k < len(run.switch_events) else []
            wall = f"{wall_s[k]:.3f}" if k < len(wall_s) else ""
            writer.writerow(
                [k + 1, f"{position:.6e}", f"{force:.6e}", int(k in run.aborted),
                 int(k in run.disturbed), int(k in run.oscillating), wall, "; ".join(events)]
            )  # fmt: skip


def _operated(per_iteration: list[list[str]]) -> str:
    """How many iterations operated a switch; a run in which none did is labelled so."""
    count = sum(1 for events in per_iteration if events)
    return f"{count}/{len(per_iteration)}" + (" (never operated the switch)" if not count else "")


def switch_event_lines(summary: dict) -> list[str]:
    """Station runs: per task and method, how many iterations operated a switch at all and the
    events of the last iteration (Markdown lines; none for runs without switch events)."""
    recorded = [
        (task, method, run["switch_events"])
        for task, runs in summary["tasks"].items()
        for method, run in runs.items()
        if "switch_events" in run
    ]
    rows = [
        f"| {task} | {LABELS.get(method, method)} | {_operated(per_iteration)} |"
        f" {', '.join(per_iteration[-1])} |"
        for task, method, per_iteration in recorded
        if per_iteration
    ]
    if not recorded:
        return []
    if not rows:  # runs on the robot record none: it has no switch state to read
        return ["", "Switch events: none read (on the robot there is no switch state)."]
    header = [
        "",
        "Switch events read from the switch box's own state (the station's `switch_state`):",
        "",
        "| task | method | iterations with switch events | events of the last iteration |",
        "|---|---|---|---|",
    ]
    return header + rows


def append_switch_events(summary: dict, directory: Path) -> None:
    """Add the switch-event table of a station reproduction to DIR/table.md."""
    lines = switch_event_lines(summary)
    if lines:
        with (directory / "table.md").open("a") as stream:
            stream.write("\n".join(lines) + "\n")
