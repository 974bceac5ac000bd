"""Learning over ur_rtde in lock step, every task, beside the simulated station.

    python -m benchmarks.lock_step_tasks [--tasks ...] [--iterations 10] [--method sg_ilc_prior]

For each task: the emulator (`apps.emulate_ur --scenario station/scenarios/<task>.yaml
--lock-step`, the emulated operator putting a stay-put switch back before every trial) and
`--iterations` trials of the method over ur_rtde through the hardware rig, then the same run on
the simulated station (same scenario, same seeds). Prints per task the position and force RMSE
of every trial over the first, for both, and the hardware path's RMSE over the station's.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))  # the emulator harness the tests use

import emulator_harness as harness  # noqa: E402

from emulator.servers import send_reset_switches  # noqa: E402
from station.experiment import (  # noqa: E402
    load_station_reference,
    resolve_scenario,
    run_job,
    station_job,
)
from station.hardware_rig import build_hardware_rig  # noqa: E402
from station.iteration_runner import IterationRunner  # noqa: E402
from station.station_rig import reference_samples  # noqa: E402
from station.tasks import load_task, task_names  # noqa: E402


def hardware_run(task: str, method: str, iterations: int) -> dict[str, np.ndarray]:
    scenario, _ = resolve_scenario(task)
    table = load_station_reference(task)
    dt = scenario.control_period_s
    reference = reference_samples(table, dt, int(round(table[-1, 0] / dt)))
    # A client at real-time priority starves the emulator on 2 cores (docs/dry_runs.md).
    config = harness.lock_stepped(dataclasses.replace(scenario.hardware_interface, rt_priority=0))

    def operator(_instruction: str) -> None:
        send_reset_switches(task, host=harness.emulator_host())

    with harness.emulator_process(
        "--scenario", f"station/scenarios/{task}.yaml", duration_s=1200.0,
        start_timeout_s=30.0, stop_timeout_s=5.0, lock_step=True,
    ):  # fmt: skip
        stays_put = task != "press_auto_reset"
        rig = build_hardware_rig(scenario, method, reference, load_task(task).u0, config,
                                 operator=operator if stays_put else None)  # fmt: skip
        try:
            result = IterationRunner(rig).run(iterations)
        finally:
            rig.close()
    if result.aborted:
        raise SystemExit(f"lock_step_tasks: {task}: trials {result.aborted} aborted")
    return {k: np.array(v) for k, v in result.rmse.items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=task_names(), choices=task_names())
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument("--method", default="sg_ilc_prior")
    args = parser.parse_args()
    for task in args.tasks:
        hw = hardware_run(task, args.method, args.iterations)
        station = run_job(station_job(*resolve_scenario(task), args.method, args.iterations))
        st = {k: np.array(v) for k, v in station.rmse.items()}
        print(f"{task} ({args.method}, {args.iterations} trials)")
        for name, run in (("ur_rtde, lock step", hw), ("station", st)):
            for signal in ("position", "force"):
                ratio = " ".join(f"{v:.4g}" for v in run[signal] / run[signal][0])
                print(f"  {name:18s} {signal:8s} first {run[signal][0]:.4g}, / first: {ratio}")
        for signal in ("position", "force"):
            ratio = " ".join(f"{v:.3g}" for v in hw[signal] / st[signal])
            print(f"  ur_rtde / station  {signal:8s} {ratio}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
