"""Benchmarks (`make bench`): prints one JSON document of measured figures.

- reduced_reproduction: wall time of the full reduced reproduction at Δt = 0.05 s, 750
  iterations, 4 tasks x the paper's 5 methods (admittance, CFDL-MFAC, ILC-MBK, our SG-ILC, the
  feed-forward ILC), and with every registered method variant;
- per_tick_us: the cost of one control tick of each LeafSystem (discrete update and/or output);
- learner_update_ms: one between-iteration update of each learner on a logged episode;
- station: real-time factor of a full station episode with contact for each task, all
  controllers in the loop, against the same scene with the plant alone, and with the plant alone
  plus Drake's differential IK working beside it (benchmarks/station_bench);
- hardware: the hardware rig over ur_rtde against the loopback UR emulator at 125 Hz (3.15) and
  500 Hz (5.11): the whole controller tick's host-side time and CPU, the driver's part, the
  control period and its jitter, with the load of the machine (benchmarks/hardware_bench);
- tick_floor: what one Simulator step of trivial Python LeafSystems costs once per control
  period at 125 and 500 Hz, in the hardware rig's shape: the floor under the hardware tick
  (benchmarks/tick_floor);
- sweep: runs per minute of a sweep on Dask with 1 and 2 local workers, reduced and station,
  and the speed-up (benchmarks/sweep_bench).
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import time
from collections.abc import Callable

import numpy as np

from benchmarks.hardware_bench import hardware_figures
from benchmarks.station_bench import station_realtime_factors
from benchmarks.sweep_bench import sweep_figures
from benchmarks.tick_floor import tick_floor
from station.experiment import Job, run_grid
from station.iteration_runner import IterationRunner
from station.reduced_station import build_reduced_station
from station.tasks import load_task, task_names
from systems.learners.registry import METHODS

PAPER_METHODS = ["admittance", "cfdl_mfac", "ilc_mbk", "sg_ilc", "ff_ilc"]


def _median_us(call: Callable[[], object], repeats: int) -> float:
    samples = []
    for _ in range(repeats):
        start = time.perf_counter_ns()
        call()
        samples.append(time.perf_counter_ns() - start)
    return float(np.median(samples)) / 1e3


def reduced_reproduction(methods: list[str], iterations: int) -> dict:
    jobs = [Job(t, m, iterations, 0.05) for t in task_names() for m in methods]
    start = time.perf_counter()
    run_grid(jobs, show_progress=False)
    wall = time.perf_counter() - start
    episodes = len(jobs) * iterations
    return {
        "methods": methods,
        "iterations": iterations,
        "wall_s": wall,
        "ms_per_episode_per_core": 1e3 * wall * min(len(jobs), os.cpu_count() or 1) / episodes,
    }


def per_tick_costs(dt: float, repeats: int = 3000) -> dict:
    """One tick of each system, with the time moved on so that nothing is served from cache."""
    task = load_task("press_auto_reset")
    rig = build_reduced_station(task, "sg_ilc", dt)
    runner = IterationRunner(rig)
    runner.run(3)  # learn something, so the schedule lookup is a real one
    root = runner.context
    systems = {
        "AdmittanceController": (rig.admittance, "update"),
        "ReducedContactPlant": (rig.plant, "update"),
        "ReferenceSource": (rig.diagram.GetSubsystemByName("reference"), "reference"),
    }
    costs = {}
    for name, (system, what) in systems.items():
        context = system.GetMyMutableContextFromRoot(root)
        ticks = iter(np.arange(10 * repeats) * dt)

        def tick(system=system, context=context, what=what, ticks=ticks) -> None:
            root.SetTime(next(ticks) % rig.duration_s)
            if what == "update":
                system.EvalUniquePeriodicDiscreteUpdate(context)
            else:
                system.GetOutputPort(what).Eval(context)

        costs[name] = _median_us(tick, repeats)
    return costs


def learner_update_costs(dt: float, repeats: int = 20) -> dict:
    costs = {}
    for method in METHODS:
        rig = build_reduced_station(load_task("press_auto_reset"), method, dt)
        runner = IterationRunner(rig)
        episode = runner.run_episode(0)
        context = runner.learner_context
        schedule, memory = rig.learner.snapshot(context)
        rig.learner.update(schedule, copy.deepcopy(memory), episode)  # warm up, first-trial work

        def update(rig=rig, schedule=schedule, memory=memory, episode=episode) -> None:
            rig.learner.update(schedule, copy.deepcopy(memory), episode)

        costs[method] = _median_us(update, repeats) / 1e3
    return costs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=750)
    args = parser.parse_args()
    report = {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "reduced_reproduction": {
            "paper_methods": reduced_reproduction(PAPER_METHODS, args.iterations),
            "all_methods": reduced_reproduction(list(METHODS), args.iterations),
        },
        "per_tick_us": {f"dt={dt}": per_tick_costs(dt) for dt in (0.008, 0.05)},
        "learner_update_ms": {f"dt={dt}": learner_update_costs(dt) for dt in (0.008, 0.05)},
        "station": station_realtime_factors(),
        "hardware": hardware_figures(),
        "tick_floor": {f"{rate}Hz": tick_floor(1.0 / rate) for rate in (125, 500)},
        "sweep": sweep_figures(),
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
