"""The robustness table: how each method fares over a family of robots, not at one of them.

From one reproduction summary per robot (station/report.py's `summarise`), per method: the
median and the worst over the robots of its mean improvement vs each baseline, the worst trial
over its first (max over robots, tasks and signals of RMSE_k / RMSE_1), on how many robots no
trial exceeded MONOTONE_BOUND × the first (and, where a held method starts where it does, on
how many none exceeded the higher of that and the held repeats' own worst), the iteration at
which it reached the paper's level (median and worst; "never" where a robot did not), the
share of robots at that level (on reduced robots also how many of those where any controller
can reach it, station/score_bound.py), the robots it diverged on, and those where any of its
trials grew an oscillation into the trial's end (its loop unstable; how many). Beside it, per
robot: each learner's improvement vs the admittance tuned on that robot, its worst trial over
its first and its paper-level iteration, with the tuned constant's own worst trial over its
first (what noise and a varying robot alone do to the ratio).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from station.metrics import PAPER_VS_ADMITTANCE, SIGNALS, json_safe
from station.report import BASELINES
from station.score_bound import LEVEL_TRIALS
from systems.learners.registry import LABELS

#: The learner's promise: no trial's RMSE above this multiple of its first trial's.
MONOTONE_BOUND = 1.05
#: Methods that repeat a learner's first trial unchanged, by the learners they are the floor of:
#: a repeat's worst trial over its first is what noise and the robot alone give that ratio.
HELD = {"admittance": "Table I", "sg_ilc_prior_held": "prior"}


def _worst_ratio(run: dict) -> float:
    ratios = [run["first_trial_ratio_max"][s] for s in SIGNALS]
    return max((r for r in ratios if r is not None), default=math.nan)


def _held_floor(runs: Mapping[str, dict], method: str) -> float | None:
    """The worst trial over its first of the held method (`HELD`) that starts where `method`
    does on this task (its first trial's RMSE the same in every signal: the same schedule on
    the same seeds), or None if none ran."""
    first = [runs[method]["rmse"][s][0] for s in SIGNALS]
    for held in HELD:
        if held != method and held in runs:
            if np.allclose([runs[held]["rmse"][s][0] for s in SIGNALS], first, rtol=1e-9):
                return _worst_ratio(runs[held])
    return None


def _within_floor(summaries: Mapping[str, dict], method: str) -> int | None:
    """On how many robots every task's worst trial over its first is within MONOTONE_BOUND or
    its held floor (`_held_floor`), whichever is higher; None where a task has no floor."""
    within = 0
    for summary in summaries.values():
        tasks = [runs for runs in summary["tasks"].values() if method in runs]
        floors = [_held_floor(runs, method) for runs in tasks]
        if any(floor is None for floor in floors):
            return None
        within += all(
            _worst_ratio(runs[method]) <= max(MONOTONE_BOUND, floor)
            for runs, floor in zip(tasks, floors, strict=True)
        )
    return within


def _within_reach(summaries: Mapping[str, dict]) -> np.ndarray | None:
    """Per robot, whether any controller can reach the paper's level there within the trials
    the level is asked in (station/score_bound.py; `paper_level_bound`, reduced robots only),
    or None where a robot has no bound."""
    bounds = [s.get("paper_level_bound") for s in summaries.values()]
    if any(b is None for b in bounds):
        return None
    return np.array(bounds) >= PAPER_VS_ADMITTANCE


def robustness_rows(summaries: Mapping[str, dict]) -> list[dict]:
    """One row per method over the robots of `summaries` (robot name -> summary)."""
    methods = list(dict.fromkeys(m for s in summaries.values() for m in s["improvement"]))
    reachable = _within_reach(summaries)
    rows = []
    for method in methods:
        row: dict = {"method": method}
        for _, key in BASELINES:
            gains = [s["improvement"][method].get(key) for s in summaries.values()]
            gains = [g for g in gains if g is not None]
            row[f"{key}_median"] = float(np.median(gains)) if gains else None
            row[f"{key}_worst"] = float(np.min(gains)) if gains else None
        worst_by_robot = {
            robot: max((_worst_ratio(runs[method]) for runs in s["tasks"].values()
                        if method in runs), default=math.nan)
            for robot, s in summaries.items()
        }  # fmt: skip
        row["worst_trial_over_first"] = max(worst_by_robot.values(), default=math.nan)
        row["robots_within_bound"] = sum(r <= MONOTONE_BOUND for r in worst_by_robot.values())
        # (Every row has every key: the CSV's columns are the first row's.)
        row["robots_within_held_floor"] = (
            None if method in HELD else _within_floor(summaries, method)
        )
        levels = [s["iterations_to_paper_level"].get(method) for s in summaries.values()]
        levels = np.array([math.inf if level is None else level for level in levels], float)
        # A robot that never reached the level counts as infinitely late (None: "never").
        for name, value in (("median", np.median(levels)), ("worst", np.max(levels))):
            row[f"paper_level_{name}"] = float(value) if np.isfinite(value) else None
        row["share_at_paper_level"] = float(np.mean(np.isfinite(levels)))
        if reachable is not None:
            row["robots_within_reach"] = int(np.sum(reachable))
            row["at_paper_level_within_reach"] = int(np.sum(np.isfinite(levels) & reachable))
        row["diverged_on"] = [
            robot for robot, s in summaries.items()
            if any(runs[method]["diverged"] for runs in s["tasks"].values() if method in runs)
        ]  # fmt: skip
        counts = {
            robot: sum(len(runs[method]["oscillating_trials"]) for runs in s["tasks"].values()
                       if method in runs)
            for robot, s in summaries.items()
        }  # fmt: skip
        row["oscillating_on"] = {robot: n for robot, n in counts.items() if n}
        row["robots"] = len(summaries)
        rows.append(row)
    return rows


def _pct(value: float | None) -> str:
    return "—" if value is None or not math.isfinite(value) else f"{100.0 * value:.1f} %"


def _markdown(rows: list[dict], summaries: Mapping[str, dict], title: str) -> str:
    keys = [key for _, key in BASELINES if any(r[f"{key}_median"] is not None for r in rows)]
    names = {key: LABELS[baseline] for baseline, key in BASELINES}
    header = (["method"] + [f"vs {names[k]}: median / worst" for k in keys]
              + [f"worst trial / first (robots ≤ {MONOTONE_BOUND})", "paper level: median / worst",
                 "robots at paper level", "diverged on",
                 "grew an oscillation on (trials)"])  # fmt: skip
    lines = [title, "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        level = " / ".join(
            "never" if row[f"paper_level_{n}"] is None else f"{row[f'paper_level_{n}']:g}"
            for n in ("median", "worst")
        )
        cells = [LABELS.get(row["method"], row["method"])]
        cells += [f"{_pct(row[f'{k}_median'])} / {_pct(row[f'{k}_worst'])}" for k in keys]
        floor = row["robots_within_held_floor"]
        cells += [
            f"{row['worst_trial_over_first']:.3g} ({row['robots_within_bound']} of"
            f" {row['robots']}"
            + ("" if floor is None else f"; {floor} within their held floor")
            + ")",
            level,
            _pct(row["share_at_paper_level"])
            + (
                f" ({row['at_paper_level_within_reach']} of the {row['robots_within_reach']}"
                " where any controller can reach it)"
                if "robots_within_reach" in row
                else ""
            ),
            ", ".join(row["diverged_on"]) or "—",
            ", ".join(f"{robot} ({n})" for robot, n in row["oscillating_on"].items()) or "—",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Robots: " + ", ".join(summaries) + "."]
    return "\n".join(lines) + "\n"


def _robot_worst(summary: dict, method: str) -> float:
    runs = [r[method] for r in summary["tasks"].values() if method in r]
    return max((_worst_ratio(run) for run in runs), default=math.nan)


def per_robot_markdown(summaries: Mapping[str, dict], tuned: str = "admittance_tuned") -> str:
    """Per robot and learner (the methods that are neither a baseline nor held): vs the
    admittance tuned on that robot / worst trial over the first / paper-level iteration; then
    the worst trial over the first of the tuned constant and of each held first trial that
    ran (`HELD`). Empty where the tuned admittance did not run."""
    if not all(tuned in s["improvement"] for s in summaries.values()):
        return ""
    ran = list(dict.fromkeys(m for s in summaries.values() for m in s["improvement"]))
    fixed = {baseline for baseline, _ in BASELINES} | set(HELD)
    methods = [m for m in ran if m not in fixed]
    held = [m for m in HELD if m in ran]
    bounded = _within_reach(summaries) is not None
    bound_column = f"bound on the paper's score, trials 1–{LEVEL_TRIALS}"
    header = ["robot"] + ([bound_column] if bounded else [])
    header += [f"{m}: vs tuned adm. / worst÷first / paper level" for m in methods]
    header += ["tuned adm.: worst÷first"] + [f"{HELD[m]} held: worst÷first" for m in held]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for robot, summary in summaries.items():
        cells = [robot] + ([_pct(summary["paper_level_bound"])] if bounded else [])
        for method in methods:
            gain = summary["improvement"].get(method, {}).get("vs_admittance_tuned")
            level = summary["iterations_to_paper_level"].get(method)
            cells.append(" / ".join((
                "—" if gain is None else f"{100.0 * gain:+.0f} %",
                f"{_robot_worst(summary, method):.2f}",
                "never" if level is None else f"{level:g}",
            )))  # fmt: skip
        cells += [f"{_robot_worst(summary, m):.2f}" for m in (tuned, *held)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_robustness(rows: list[dict], summaries: Mapping[str, dict], args, out: Path) -> None:
    """DIR/robustness.md, .csv and .json (the rows and each robot's improvements)."""
    title = (f"# Robustness — {len(summaries)} robots, {args.iterations} iterations,"
             f" Δt = {args.control_period} s")  # fmt: skip
    per_robot = per_robot_markdown(summaries)
    text = _markdown(rows, summaries, title) + (
        f"\n## Per robot\n\n{per_robot}" if per_robot else ""
    )
    (out / "robustness.md").write_text(text)
    with (out / "robustness.csv").open("w", newline="") as stream:
        writer = csv.DictWriter(stream, fieldnames=list(rows[0]) if rows else ["method"])
        writer.writeheader()
        for row in rows:
            oscillating = " ".join(f"{robot}:{n}" for robot, n in row["oscillating_on"].items())
            writer.writerow(
                {**row, "diverged_on": " ".join(row["diverged_on"]), "oscillating_on": oscillating}
            )
    document = {
        "rows": rows,
        "improvement_by_robot": {robot: s["improvement"] for robot, s in summaries.items()},
        "iterations_to_paper_level_by_robot": {
            robot: s["iterations_to_paper_level"] for robot, s in summaries.items()
        },
        "paper_level_bound_by_robot": {
            robot: s.get("paper_level_bound") for robot, s in summaries.items()
        },
    }
    (out / "robustness.json").write_text(json.dumps(json_safe(document), indent=1))
