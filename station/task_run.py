"""One learning run on the simulated station, written to a run directory (apps/run_task.py).

`run_task(prepare_run(settings))` runs N iterations of one method on one scenario with the
IterationRunner (through experiment.run_job, fidelity "station") and writes into the run
directory:

    scenario.yaml        the resolved scenario (file + overrides)
    reference.csv        the station reference the run tracks (the task's shipped one or
                         --reference FILE), with reference.scenario.yaml, the scenario it was
                         recorded with (station/reference_recording.py); a resumed run keeps it
    summary.json         report.summarise's schema (as the reduced reproduction) plus
                         "switch_events": one list of event strings per iteration, and the run's
                         scenario, method, replays, versions and wall time
    metrics.csv          per iteration: RMSE, aborted, disturbed, oscillating (its loop
                         unstable), wall time, switch events
    learning_curve.png   RMSE per iteration;  tracking.png: first and last trial
    replay_first.html    Meshcat recordings (StaticHtml) of the first and the last episode
    replay_last.html
    diagram.dot / .svg   with `graphviz`: the Diagram (SVG when Graphviz's dot is installed)

A Meshcat instance is always used, for the replays; with `meshcat` the caller's live one also
shows the current iteration and the last RMSE.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

from pydrake.geometry import Meshcat
from tqdm import tqdm

from station.checkpoint import (
    CHECKPOINT,
    Checkpoint,
    CheckpointWriter,
    clear_run_files,
    load_checkpoint,
)
from station.episode_recording import (
    MeshcatLabel,
    MeshcatReplays,
    SwitchEventLog,
    frame_station,
    quiet_meshcat,
)
from station.experiment import (
    HARDWARE,
    STATION,
    Job,
    JobResult,
    job_reference_path,
    resolve_scenario,
    run_job,
    station_job,
    station_reference_path,
)
from station.hardware.operator import operator_for
from station.hardware.rtde_link import (
    DASHBOARD_PORT,
    RTDE_PORT,
    HardwareConnectionError,
    probe_reachable,
)
from station.iteration_runner import IterationRunner, RunResult
from station.metrics import json_safe
from station.reference_recording import recording_path
from station.report import (
    plot_learning_curve,
    plot_tracking,
    summarise,
    write_metrics_csv,
)
from station.scenario import Scenario, dump_scenario
from station.tasks import TaskError, load_task
from systems.learners.base import Episode

DOT = "/usr/bin/dot"
RUN_REFERENCE = "reference.csv"


@dataclass
class TaskRunSettings:
    """What to run: a scenario file (or task name), a method ("": the scenario's learner), N
    iterations, the run directory."""

    scenario: str
    method: str
    iterations: int
    out: Path
    overrides: str = ""
    graphviz: bool = False
    show_progress: bool = True
    hardware: bool = False  # run on the scenario's hardware_interface (the apps' --hardware)
    resume: bool = False  # continue the run in `out` from its checkpoint (scenario, method kept)
    reference: str = ""  # station reference CSV (default: the task's shipped one)


@dataclass
class TaskRunOutcome:
    result: JobResult
    summary: dict
    files: dict[str, Path] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def keep_reference(source: Path, out: Path) -> Path:
    """Copy a reference CSV and its recording (if any) into the run directory; the copy's path.
    A stale recording from an earlier run there is removed, so it cannot vouch for the copy."""
    kept = out / RUN_REFERENCE
    recording = recording_path(kept)
    if source.resolve() != kept.resolve():
        recording.unlink(missing_ok=True)
        shutil.copyfile(source, kept)
        if recording_path(source).is_file():
            shutil.copyfile(recording_path(source), recording)
    return kept


def write_graphviz(diagram_dot: str, directory: Path) -> tuple[dict[str, Path], str]:
    """diagram.dot, and diagram.svg when Graphviz's dot is installed; the files and a note."""
    dot_path = directory / "diagram.dot"
    dot_path.write_text(diagram_dot)
    files = {"diagram_dot": dot_path}
    if not Path(DOT).is_file() and shutil.which("dot") is None:
        return files, f"Graphviz's dot is not installed: wrote {dot_path} only (no SVG)"
    svg_path = directory / "diagram.svg"
    subprocess.run([shutil.which("dot") or DOT, "-Tsvg", str(dot_path), "-o", str(svg_path)],
                   check=True, timeout=120)  # fmt: skip
    files["diagram_svg"] = svg_path
    return files, f"wrote {svg_path}"


class _RunProgress:
    """Per-iteration wall times, the progress bar, and the diagram export at attach."""

    def __init__(
        self,
        settings: TaskRunSettings,
        on_diagram: Callable[[str], None],
        wall_s: list[float] | None = None,
    ) -> None:
        self.wall_s: list[float] = list(wall_s or [])
        self._on_diagram = on_diagram
        self._bar = tqdm(total=settings.iterations, initial=len(self.wall_s), unit="it",
                         desc=settings.method, disable=not settings.show_progress)  # fmt: skip
        self._start = time.perf_counter()

    def attach(self, runner: IterationRunner) -> None:
        self._on_diagram(runner.rig.diagram.GetGraphvizString())
        self._start = time.perf_counter()

    def after_episode(self, k: int, episode: Episode, rmse: dict[str, float]) -> None:
        now = time.perf_counter()
        self.wall_s.append(now - self._start)
        self._start = now
        self._bar.set_postfix(x=f"{rmse['position']:.2e}", f=f"{rmse['force']:.2e}")
        self._bar.update(1)

    def finish(self, result: RunResult) -> None:
        self._bar.close()


@dataclass
class PreparedRun:
    """A run whose inputs have all been checked (`prepare_run`), not yet started."""

    settings: TaskRunSettings
    job: Job
    resume: Checkpoint | None

    @property
    def scenario(self) -> Scenario:
        return self.job.scenario


def prepare_run(settings: TaskRunSettings) -> PreparedRun:
    """Check everything a run needs before its directory is touched: the scenario, the reference
    it was recorded with, and on the robot the operator and that the robot answers. Raises
    TaskError (one line, naming the file and field). With `settings.resume` the run in
    `settings.out` goes on from its checkpoint, with the scenario and method it was started
    with."""
    out = settings.out
    resume = load_checkpoint(out) if settings.resume else None
    if resume is not None:
        done = resume.result.completed
        if resume.result.diverged or settings.iterations <= done:
            why = "it diverged" if resume.result.diverged else f"{done} iterations are done"
            raise TaskError(
                f"{out / CHECKPOINT}: nothing to resume ({why}); accepted: --iterations > {done}"
            )
        kept = out / RUN_REFERENCE
        if not kept.is_file():
            raise TaskError(
                f"{kept}: missing; a resumed run goes on with the reference it started with"
                " (put the copy back, or start a new run)"
            )
        settings = replace(settings, scenario=str(out / "scenario.yaml"), method=resume.method,
                           overrides="", reference=str(kept))  # fmt: skip
    scenario, source = resolve_scenario(
        settings.scenario, settings.overrides, hardware=settings.hardware
    )
    if resume is not None and resume.hardware != scenario.hardware:
        where = (
            "on the robot: resume it with --hardware"
            if resume.hardware
            else "in simulation: resume it without --hardware"
        )
        raise TaskError(f"{out / CHECKPOINT}: the run was made {where}")
    settings = replace(settings, method=settings.method or scenario.learner)
    # A reference recorded for another scenario fails here, before the run directory is made.
    job = station_job(scenario, source, settings.method, settings.iterations,
                      reference=settings.reference)  # fmt: skip
    if job.fidelity == HARDWARE:
        # No operator for a switch that must be put back, or an unreachable robot, fails here,
        # before the run directory is made.
        operator_for(scenario.task)
        hardware = scenario.hardware_interface
        try:
            probe_reachable(hardware.robot_ip, (RTDE_PORT, DASHBOARD_PORT),
                            hardware.connect_timeout_s)  # fmt: skip
        except HardwareConnectionError as error:
            raise TaskError(f"{source}: hardware_interface.{error}") from None
    return PreparedRun(settings, job, resume)


def run_task(prepared: PreparedRun, meshcat: Meshcat | None = None) -> TaskRunOutcome:
    """Run and write the run directory (module docstring); `meshcat`: a live viewer, if any.
    With a resume, the run goes on to `settings.iterations` in all."""
    settings, job, resume = prepared.settings, prepared.job, prepared.resume
    scenario = job.scenario
    out = settings.out
    task = load_task(scenario.task)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {"scenario": out / "scenario.yaml"}
    if resume is None:
        clear_run_files(out)
        files["scenario"].write_text(dump_scenario(scenario))
        job = replace(job, reference=str(keep_reference(job_reference_path(job), out)))
    files["reference"] = job_reference_path(job)
    notes: list[str] = []

    def on_diagram(dot: str) -> None:
        if settings.graphviz:
            written, note = write_graphviz(dot, out)
            files.update(written)
            notes.append(note)

    viewer = meshcat or quiet_meshcat()
    frame_station(viewer)
    replays = MeshcatReplays(viewer, settings.iterations, out / "replay_first.html",
                             out / "replay_last.html", live=meshcat is not None,
                             keep_first=resume is not None)  # fmt: skip
    progress = _RunProgress(settings, on_diagram, resume.wall_s if resume else None)
    on_robot = job.fidelity == HARDWARE
    events = None if on_robot else SwitchEventLog()
    observers: list = [replays, progress]
    if meshcat is not None:
        units = (task.axis.position_unit, task.axis.force_unit)
        observers.append(MeshcatLabel(meshcat, settings.iterations, *units))
    # Last: it checkpoints what the others recorded of the iteration.
    observers.append(CheckpointWriter(out, settings.method, settings.iterations,
                                      events.per_iteration if events else [], progress.wall_s,
                                      resume, on_robot))  # fmt: skip
    start = time.perf_counter()
    result = run_job(job, observers=observers, meshcat=viewer, events=events, resume=resume)
    wall = time.perf_counter() - start
    files["replay_first"], files["replay_last"] = replays.first_path, replays.last_path
    if result.disturbed:
        notes.append(
            f"{len(result.disturbed)} of {len(result.rmse['position'])} trials disturbed (a tick"
            " read no new controller package, or skipped one), not learned from; against the"
            " emulator on a busy machine, run it in lock step (docs/dry_runs.md)"
        )

    summary = summarise([result], STATION, settings.iterations, scenario.control_period_s)
    summary["switch_events"] = result.switch_events
    summary["hardware"] = result.hardware
    summary["faults"] = {str(k + 1): message for k, message in result.faults.items()}
    summary["disturbed"] = {str(k + 1): message for k, message in result.disturbed.items()}
    summary["stopped_on_fault"] = result.stopped_on_fault
    summary["resumed_at"] = resume.result.completed + 1 if resume is not None else None
    summary["scenario"] = str(settings.scenario)
    summary["overrides"] = settings.overrides
    summary["reference"] = settings.reference or str(station_reference_path(scenario.task))
    summary["method"] = settings.method
    summary["replays"] = {
        "first": replays.first_path.name,
        "last": replays.last_path.name,
        "last_iteration": None if replays.last_iteration is None else replays.last_iteration + 1,
    }
    # The whole run's: after a resume, this process plus the iterations run before it.
    summary["wall_time_s"] = wall + (sum(resume.wall_s) if resume is not None else 0.0)
    files["summary"] = out / "summary.json"
    files["summary"].write_text(json.dumps(json_safe(summary), indent=1, allow_nan=False))
    files["metrics"] = out / "metrics.csv"
    write_metrics_csv(result, progress.wall_s, files["metrics"])
    files["learning_curve"] = out / "learning_curve.png"
    plot_learning_curve(task, result, files["learning_curve"])
    files["tracking"] = out / "tracking.png"
    plot_tracking(task, result, files["tracking"])
    return TaskRunOutcome(result, summary, files, notes)


def _compact(events: list[str]) -> str:
    """Events in order of first appearance, repeats counted ("button_1 pressed x9")."""
    counts = Counter(events)
    return ", ".join(e + (f" x{counts[e]}" if counts[e] > 1 else "") for e in counts) or "—"


def rmse_table(outcome: TaskRunOutcome) -> str:
    """The RMSE per iteration as a Markdown table, with the switch events of each (summary.json
    and metrics.csv keep them in full)."""
    task = load_task(outcome.result.task)
    rmse = outcome.result.rmse
    lines = [
        f"| iteration | position RMSE ({task.axis.position_unit}) |"
        f" force RMSE ({task.axis.force_unit}) | switch events |",
        "|---|---|---|---|",
    ]
    for k, (x, f) in enumerate(zip(rmse["position"], rmse["force"], strict=True)):
        events = outcome.result.switch_events[k] if k < len(outcome.result.switch_events) else []
        flag = " (aborted)" if k in outcome.result.aborted else ""
        flag += " (disturbed: not learned from)" if k in outcome.result.disturbed else ""
        flag += (
            " (grew an oscillation: its loop unstable)" if k in outcome.result.oscillating else ""
        )
        lines.append(f"| {k + 1}{flag} | {x:.4e} | {f:.4e} | {_compact(events)} |")
    if outcome.result.diverged:
        lines.append(f"\ndiverged at iteration {outcome.result.diverged_at + 1} (stopped there)")
    return "\n".join(lines)
