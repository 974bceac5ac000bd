"""A sweep's results as a table (one row per run), its report and its figures.

Each row holds the run's axis values and outcome (sweep/cell.py), and what needs the other runs
of its group — the same task, robot, seed, control period, fidelity and iterations: the mean
improvement over {position, force} of its final RMSE vs each baseline that ran in the group
(None where the baseline diverged or did not run), and the first iteration at the paper's level
(98.21 % vs Table I's admittance and 91.52 % vs CFDL-MFAC at their last iteration; None: never,
or the two baselines are not in the sweep). Written as Parquet (pyarrow) and CSV; the report
gives, per task and method, the median and the 5–95 % band over robots and seeds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from station.metrics import SIGNALS, iterations_to_level
from station.report import BASELINES, subplots
from systems.learners.registry import LABELS

GROUP = ("task", "robot", "seed", "control_period_s", "fidelity", "iterations")
AXES = ("task", "method", "robot", "seed", "control_period_s", "fidelity", "iterations")
OUTCOME = (
    "final_rmse_position", "final_rmse_force", "first_rmse_position", "first_rmse_force",
    "worst_trial_over_first", "diverged", "aborted", "switch_operations", "wall_s",
)  # fmt: skip
IMPROVEMENTS = tuple(key for _, key in BASELINES)
COLUMNS = (*AXES, "status", *OUTCOME, *IMPROVEMENTS, "paper_level_iteration", "digest", "error")


def _finals(row: dict) -> dict[str, float]:
    return {s: row[f"final_rmse_{s}"] for s in SIGNALS}


def _improvement(result: dict, baseline: dict | None) -> float | None:
    """Mean over the signals of 1 - final RMSE / the baseline's (None: no usable baseline)."""
    if baseline is None or baseline["diverged"]:
        return None
    ratios = [1.0 - result[f"final_rmse_{s}"] / baseline[f"final_rmse_{s}"] for s in SIGNALS]
    value = float(np.mean(ratios))
    return value if math.isfinite(value) else None


def table_rows(results: Sequence[dict], failures: Sequence[dict]) -> list[dict]:
    """Rows in COLUMNS' order: the finished runs with their group's comparisons, then the
    failed ones (status "failed", their error)."""
    groups: dict[tuple, dict[str, dict]] = {}
    for result in results:
        groups.setdefault(tuple(result[k] for k in GROUP), {})[result["method"]] = result
    rows = []
    for result in results:
        group = groups[tuple(result[k] for k in GROUP)]
        row = {key: result.get(key) for key in COLUMNS}
        row["status"], row["error"] = "ok", None
        for baseline, key in BASELINES:
            row[key] = _improvement(result, group.get(baseline))
        admittance, cfdl = group.get("admittance"), group.get("cfdl_mfac")
        row["paper_level_iteration"] = None
        if admittance and cfdl and not (admittance["diverged"] or cfdl["diverged"]):
            task = result["task"]
            row["paper_level_iteration"] = iterations_to_level(
                {task: result["rmse"]}, {task: _finals(admittance)}, {task: _finals(cfdl)}
            )
        rows.append(row)
    for failure in failures:
        row = {key: failure.get(key) for key in COLUMNS}
        row["status"] = "failed"
        rows.append(row)
    return rows


def write_table(rows: list[dict], out: Path) -> list[Path]:
    """`out`/results.parquet and results.csv (pandas and polars read both); their paths."""
    import pyarrow as pa
    import pyarrow.csv as pa_csv
    import pyarrow.parquet as pq

    schema = pa.schema(
        [
            *(pa.field(k, pa.string()) for k in ("task", "method", "robot")),
            pa.field("seed", pa.int64()), pa.field("control_period_s", pa.float64()),
            pa.field("fidelity", pa.string()), pa.field("iterations", pa.int64()),
            pa.field("status", pa.string()),
            *(pa.field(k, pa.float64()) for k in OUTCOME[:5]),
            pa.field("diverged", pa.bool_()), pa.field("aborted", pa.int64()),
            pa.field("switch_operations", pa.int64()), pa.field("wall_s", pa.float64()),
            *(pa.field(k, pa.float64()) for k in IMPROVEMENTS),
            pa.field("paper_level_iteration", pa.int64()),
            pa.field("digest", pa.string()), pa.field("error", pa.string()),
        ]
    )  # fmt: skip
    table = pa.Table.from_pylist(rows, schema=schema)
    paths = [out / "results.parquet", out / "results.csv"]
    pq.write_table(table, paths[0])
    pa_csv.write_csv(table, paths[1])
    return paths


def _band(values: Sequence[float | None], scale: float = 1.0, unit: str = "") -> str:
    """median [5 %, 95 %] of the finite values (× scale), e.g. "72.7 % [65.7, 79.7]"."""
    finite = np.array([v for v in values if v is not None and math.isfinite(v)], float) * scale
    if not finite.size:
        return "—"
    low, mid, high = np.percentile(finite, [5, 50, 95])
    return f"{mid:.3g}{unit} [{low:.3g}, {high:.3g}]"


def report(rows: list[dict], title: str) -> str:
    """Markdown: per task and method, median [5 %, 95 %] over robots and seeds."""
    ok = [r for r in rows if r["status"] == "ok"]
    keys = [k for k in IMPROVEMENTS if any(r[k] is not None for r in ok)]
    names = {key: LABELS[baseline] for baseline, key in BASELINES}
    header = ["Δt (s)", "task", "method", "runs"] + [f"vs {names[k]}" for k in keys]
    header += ["worst trial / first", "paper level (iteration)", "diverged"]
    lines = [title, "", "Median [5 %, 95 %] over the robots and seeds of each task and period.",
             "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]  # fmt: skip
    cells = sorted({(r["control_period_s"], r["task"], r["method"]) for r in ok})
    for period, task, method in cells:
        mine = [r for r in ok if (r["control_period_s"], r["task"], r["method"])
                == (period, task, method)]  # fmt: skip
        levels = [r["paper_level_iteration"] for r in mine]
        reached = [v for v in levels if v is not None]
        level = f"{len(reached)}/{len(mine)} runs" + (f", median {np.median(reached):g}"
                                                      if reached else "")  # fmt: skip
        line = [f"{period:g}", task, LABELS.get(method, method), str(len(mine))]
        line += [_band([r[k] for r in mine], 100.0, " %") for k in keys]
        line += [_band([r["worst_trial_over_first"] for r in mine]), level,
                 str(sum(bool(r["diverged"]) for r in mine))]  # fmt: skip
        lines.append("| " + " | ".join(line) + " |")
    failed = [r for r in rows if r["status"] == "failed"]
    lines += ["", f"{len(ok)} runs finished, {len(failed)} failed."]
    lines += [f"- failed: {r['task']} / {r['method']} / {r['robot']} / seed {r['seed']}:"
              f" {r['error']}" for r in failed]  # fmt: skip
    return "\n".join(lines) + "\n"


def plot_bands(rows: list[dict], out: Path) -> list[Path]:
    """Per task and control period: each method's improvement vs each baseline and its worst
    trial over its first, median and 5–95 % band over robots and seeds
    (`bands_<task>_<period>.png`)."""
    ok = [r for r in rows if r["status"] == "ok"]
    keys = [k for k in IMPROVEMENTS if any(r[k] is not None for r in ok)] + [
        "worst_trial_over_first"
    ]
    paths = []
    for period, task in sorted({(r["control_period_s"], r["task"]) for r in ok}):
        group = [r for r in ok if (r["control_period_s"], r["task"]) == (period, task)]
        methods = sorted({r["method"] for r in group})
        figure, axes = subplots(1, len(keys), (2.6 * len(keys) + 3.0, 0.4 * len(methods) + 1.5))
        axes = np.atleast_1d(axes)
        for axis, key in zip(axes, keys, strict=True):
            ratio = key == "worst_trial_over_first"
            for i, method in enumerate(methods):
                values = [r[key] for r in group if r["method"] == method]
                finite = [v for v in values if v is not None and math.isfinite(v)]
                if finite:
                    band = np.percentile(finite, [5, 50, 95])
                    # Improvements below -100 % are drawn at the axis' edge.
                    low, mid, high = band if ratio else np.clip(band, -1.0, 1.0)
                    axis.plot([low, high], [i, i], color="C0", linewidth=4, alpha=0.4)
                    axis.plot([mid], [i], "o", color="C0")
            if ratio:
                axis.set_xscale("log")
                axis.axvline(1.05, color="k", linewidth=0.5)
            else:
                axis.set_xlim(-1.05, 1.05)
            axis.set_yticks(range(len(methods)), [LABELS.get(m, m) for m in methods]
                            if axis is axes[0] else [])  # fmt: skip
            axis.set_title(key.replace("_", " "), fontsize="small")
        figure.suptitle(f"{task}, Δt = {period:g} s")
        figure.tight_layout()
        path = out / f"bands_{task}_{period:g}.png"
        figure.savefig(path, dpi=90)
        paths.append(path)
    return paths


def plot_curves(results: Sequence[dict], out: Path) -> Path:
    """The learning curves' spread: per task, control period and method, the position RMSE over
    its first trial's, median and 5–95 % band over robots and seeds (a row per period)."""
    tasks = sorted({r["task"] for r in results})
    periods = sorted({r["control_period_s"] for r in results})
    figure, axes = subplots(len(periods), len(tasks), (4.5 * len(tasks), 3.5 * len(periods)))
    axes = np.atleast_2d(axes).reshape(len(periods), len(tasks))
    for axis, (period, task) in zip(axes.flat, [(p, t) for p in periods for t in tasks],
                                    strict=True):  # fmt: skip
        mine = [r for r in results if (r["control_period_s"], r["task"]) == (period, task)]
        for i, method in enumerate(sorted({r["method"] for r in mine})):
            curves = [np.asarray(r["rmse"]["position"], float) / r["rmse"]["position"][0]
                      for r in mine if r["method"] == method
                      and r["rmse"]["position"] and r["rmse"]["position"][0]]  # fmt: skip
            if not curves:
                continue
            length = min(len(c) for c in curves)
            stack = np.array([c[:length] for c in curves])
            k = np.arange(1, length + 1)
            low, mid, high = np.nanpercentile(stack, [5, 50, 95], axis=0)
            axis.fill_between(k, low, high, color=f"C{i}", alpha=0.2)
            axis.plot(k, mid, color=f"C{i}", label=LABELS.get(method, method))
        axis.set_yscale("log")
        axis.set_xlabel("iteration")
        axis.set_title(f"{task}, Δt = {period:g} s")
    for row in axes:
        row[0].set_ylabel("position RMSE / first trial's")
    axes.flat[-1].legend(fontsize="small")
    figure.tight_layout()
    path = out / "learning_curves.png"
    figure.savefig(path, dpi=90)
    return path
