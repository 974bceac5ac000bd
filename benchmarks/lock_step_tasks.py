"""Learning over ur_rtde, every task, beside the simulated station: in lock step or in real time.

    python -m benchmarks.lock_step_tasks [--tasks ...] [--iterations 10] [--method sg_ilc_prior]
        [--real-time [--physics-core N]] [--replay] [--override YAML] [--runs 1]

For each task: the emulator (`apps.emulate_ur --scenario station/scenarios/<task>.yaml
--lock-step`, or in real time with the widened staleness limits of a dry run on a shared
machine; the emulated operator putting a stay-put switch back before every trial) and
`--iterations` trials of the method over ur_rtde through the hardware rig, then the same run on
the simulated station (same scenario, same seeds). Prints per task the position and force RMSE
of every trial over the first, for both, the hardware path's RMSE over the station's, and
where the two learners decided differently, each one's events.
--replay: the station learns first, and the hardware path runs the station's schedules in its
order, trial by trial, instead of learning from its own trials: the two rigs compared at every
iteration on the same schedules, apart from where the learners would branch (a step accepted
on one and refused on the other follows differences far below the RMSE's).
--override applies a scenario override to both (and to the emulator's station), e.g.
"{ft_sensor: {force_noise_std_N: 0.0, torque_noise_std_Nm: 0.0}}" (in real time the emulator
draws its sensor noise once, the station per trial; in lock step both draw each trial's alike).
--physics-core N (real time): the emulator's physics process on core N alone, its servers and
this client on the other cores (`apps.emulate_ur --physics-core`): a controller whose physics
no other work on the machine delays, as a UR's cycle is its own computer's.
--runs N: the hardware path N times per task, each against a fresh emulator (the station once),
and per task the spread over the runs: the last trial over the first, the worst learned trial
over the first, how many runs ran all their trials (a fault stops a run), and how many of
those end at or under TARGET_LAST_RATIO (position, force) with no learned trial above
TARGET_WORST_RATIO (issue 17's real-time target).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))  # the emulator harness the tests use

import emulator_harness as harness  # noqa: E402

from emulator.servers import send_reset_switches  # noqa: E402
from station.experiment import build_rig, resolve_scenario, run_job, station_job  # noqa: E402
from station.iteration_runner import IterationRunner  # noqa: E402
from station.metrics import episode_rmse  # noqa: E402
from station.tasks import task_names  # noqa: E402
from systems.learners.base import Episode, Schedule  # noqa: E402


def replayed(runner: IterationRunner, schedules: list[Schedule]) -> dict[str, list[float]]:
    """The RMSE of each of `schedules` run in turn on the runner's rig, its learner's schedule
    set to each before its trial and never updated; ends at the first aborted trial."""
    learner, context = runner.rig.learner, runner.learner_context
    rmse: dict[str, list[float]] = {"position": [], "force": []}
    for k, schedule in enumerate(schedules):
        learner.restore(context, (schedule, learner.memory(context)))
        episode = runner.run_episode(k)
        if episode.aborted:
            runner.result.aborted.append(k)
            break
        for signal, value in episode_rmse(episode).items():
            rmse[signal].append(value)
    return rmse


class _Schedules:
    """An EpisodeObserver keeping the schedule each trial ran."""

    def __init__(self) -> None:
        self.schedules: list[Schedule] = []

    def attach(self, _runner: IterationRunner) -> None:
        pass

    def after_episode(self, _k: int, episode: Episode, _rmse: dict[str, float]) -> None:
        self.schedules.append(Schedule(episode.parameters.copy(), episode.feedforward.copy()))

    def finish(self, _result: object) -> None:
        pass


#: The real-time target over ur_rtde: the last trial's position and force RMSE over the first
#: at most these, and no learned trial above TARGET_WORST_RATIO times the first.
TARGET_LAST_RATIO = {"position": 0.05, "force": 0.3}
TARGET_WORST_RATIO = 1.1


def spread_over_runs(
    runs: list[dict[str, np.ndarray]], iterations: int, disturbed: list[dict[int, str]]
) -> dict[str, object]:
    """Over the runs of one task (each its RMSE per trial, and its disturbed trials, 0-based):
    per signal the range of the last trial over the first and the worst learned trial over the
    first, how many runs ran all `iterations` trials, how many of those meet the target
    (TARGET_LAST_RATIO, TARGET_WORST_RATIO), how many trials were disturbed in all and in how
    many complete runs the last one was."""
    complete = [run for run in runs if len(run["position"]) == iterations]
    spread: dict[str, object] = {"runs": len(runs), "complete": len(complete)}
    spread["disturbed_trials"] = sum(len(trials) for trials in disturbed)
    spread["last_trial_disturbed"] = sum(
        1
        for run, trials in zip(runs, disturbed, strict=True)
        if len(run["position"]) == iterations and iterations - 1 in trials
    )
    met = [True] * len(complete)
    for signal, target in TARGET_LAST_RATIO.items():
        last = np.array([run[signal][-1] / run[signal][0] for run in complete])
        worst = np.array([np.max(run[signal][1:] / run[signal][0]) for run in complete])
        spread[signal] = {
            "last_over_first": [float(np.min(last)), float(np.max(last))] if complete else [],
            "worst_over_first": float(np.max(worst)) if complete else None,
        }
        met = [bool(m and a <= target and w <= TARGET_WORST_RATIO)
               for m, a, w in zip(met, last, worst, strict=True)]  # fmt: skip
    spread["target_met"] = sum(met)
    return spread


def station_run(
    task: str, method: str, iterations: int, override: str = ""
) -> tuple[dict[str, np.ndarray], list[str], list[Schedule]]:
    """The simulated station's RMSE per trial, its learner's events and the schedule of every
    trial."""
    kept = _Schedules()
    result = run_job(station_job(*resolve_scenario(task, override), method, iterations),
                     observers=[kept])  # fmt: skip
    rmse = {k: np.array(v) for k, v in result.rmse.items()}
    return rmse, result.learner.get("events", []), kept.schedules


def hardware_run(
    task: str,
    method: str,
    iterations: int,
    real_time: bool,
    override: str = "",
    schedules: list[Schedule] | None = None,
    physics_core: int | None = None,
) -> tuple[dict[str, np.ndarray], list[str], dict[int, str]]:
    """The run's RMSE per trial, its learner's events and its disturbed trials (0-based: why
    each was not learned from); with `schedules`, those replayed (`replayed`) instead of
    learning."""
    scenario, source = resolve_scenario(task, override)
    # A client at real-time priority starves the emulator on 2 cores (docs/dry_runs.md).
    config = dataclasses.replace(scenario.hardware_interface, rt_priority=0)
    if real_time:
        config = harness.at_emulator_host(config)
        sensor = dataclasses.replace(config.ft_source, stale_after_s=harness.WIDE_FT_STALE_AFTER_S)
        config = dataclasses.replace(
            config, ft_source=sensor, max_data_delay_s=harness.WIDE_DATA_DELAY_S,
            stale_cycles=harness.wide_stale_cycles(config.controller_rate_hz),
        )  # fmt: skip
    else:
        config = harness.lock_stepped(config)

    def operator(_instruction: str) -> None:
        send_reset_switches(task, host=harness.emulator_host())

    emulated = ["--override", override] if override else []
    if physics_core is not None:
        emulated += ["--physics-core", str(physics_core)]
    with harness.emulator_process(
        "--scenario", f"station/scenarios/{task}.yaml", *emulated, duration_s=1200.0,
        start_timeout_s=30.0, stop_timeout_s=5.0, lock_step=not real_time,
    ):  # fmt: skip
        # The emulator started with every core (it places its physics itself); the client, and
        # the threads it starts from here on, then leave the physics' core.
        everywhere = os.sched_getaffinity(0)
        if physics_core is not None:
            os.sched_setaffinity(0, everywhere - {physics_core})
        robot = dataclasses.replace(scenario, hardware=True, hardware_interface=config)
        rig = build_rig(station_job(robot, source, method, iterations), operator=operator)
        try:
            runner = IterationRunner(rig)
            if schedules is None:
                result = runner.run(iterations)
                rmse = result.rmse
            else:
                rmse, result = replayed(runner, schedules), runner.result
            fault = rig.status_fault(runner.context)
            report = rig.learner.report(*rig.learner.snapshot(runner.learner_context))
        finally:
            rig.close()
            os.sched_setaffinity(0, everywhere)
    if result.aborted:  # the run stops at its first fault: the trials before it are reported
        print(f"{task}: trial {result.aborted[-1] + 1} stopped: {fault}")
    return {k: np.array(v) for k, v in rmse.items()}, report.get("events", []), result.disturbed


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=task_names(), choices=task_names())
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument("--method", default="sg_ilc_prior")
    parser.add_argument("--real-time", action="store_true", help="the emulator in real time")
    parser.add_argument(
        "--replay", action="store_true", help="the hardware path runs the station's schedules"
    )
    parser.add_argument("--override", default="", help="a scenario override for both (YAML)")
    parser.add_argument("--runs", type=int, default=1, help="hardware runs per task")
    parser.add_argument(
        "--physics-core", type=int, default=None, metavar="N",
        help="real time: the emulator's physics on core N alone, everything else off it",
    )  # fmt: skip
    args = parser.parse_args()
    if args.runs < 1 or (args.runs > 1 and args.replay):
        parser.error(f"--runs {args.runs}: accepted: 1 or more, and 1 with --replay")
    if args.physics_core is not None:
        cores = os.sched_getaffinity(0)
        if not args.real_time or args.physics_core not in cores or len(cores) < 2:
            parser.error(
                f"--physics-core {args.physics_core}: accepted with --real-time, one of the"
                f" cores this process may use {sorted(cores)}, two at least"
            )
    mode = ("real time" if args.real_time else "lock step") + (", replay" if args.replay else "")
    for task in args.tasks:
        if args.replay:
            st, st_events, schedules = station_run(
                task, args.method, args.iterations, args.override
            )
            hw, hw_events, _ = hardware_run(
                task, args.method, args.iterations, args.real_time, args.override, schedules,
                args.physics_core,
            )  # fmt: skip
            ran = len(hw["position"])
            st = {k: v[:ran] for k, v in st.items()}
        else:
            runs = [hardware_run(task, args.method, args.iterations, args.real_time, args.override,
                                 physics_core=args.physics_core)
                    for _ in range(args.runs)]  # fmt: skip
            hw, hw_events, disturbed = runs[-1]
            ran = len(hw["position"])
            if args.runs == 1:
                for trial, why in disturbed.items():
                    print(f"  trial {trial + 1} not learned from: {why}")
            st, st_events, _ = station_run(task, args.method, ran, args.override)
            if args.runs > 1:
                for k, (run, events, disturbed) in enumerate(runs, 1):
                    for signal in ("position", "force"):
                        ratio = " ".join(f"{v:.3g}" for v in run[signal] / run[signal][0])
                        print(f"  run {k} {signal:8s} first {run[signal][0]:.4g}, / first: {ratio}")
                    for trial, why in disturbed.items():
                        print(f"  run {k} trial {trial + 1} not learned from: {why}")
                    print(f"  run {k} learner: " + "; ".join(events))
                spread = spread_over_runs(
                    [run for run, _, _ in runs], args.iterations, [trials for *_, trials in runs]
                )
                print(f"{task}: over {args.runs} runs {json.dumps(spread)}")
        print(f"{task} ({args.method}, {ran} trials{', the last run' if args.runs > 1 else ''})")
        for name, run in ((f"ur_rtde, {mode}", hw), ("station", st)):
            for signal in ("position", "force"):
                ratio = " ".join(f"{v:.4g}" for v in run[signal] / run[signal][0])
                print(f"  {name:18s} {signal:8s} first {run[signal][0]:.4g}, / first: {ratio}")
        for signal in ("position", "force"):
            ratio = " ".join(f"{v:.3g}" for v in hw[signal] / st[signal])
            print(f"  ur_rtde / station  {signal:8s} {ratio}")
        # Where the two runs part, their learners' decisions say why.
        if not args.replay and hw_events != st_events:
            for name, events in (("ur_rtde", hw_events), ("station", st_events)):
                print(f"  {name} learner: " + "; ".join(events))
    return 0


if __name__ == "__main__":
    sys.exit(main())
