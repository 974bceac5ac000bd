"""A sweep's specification (sweeps/<name>.yaml) and the cells it expands to.

The spec names the axes — tasks, methods, robots (a family's members, or members given inline),
noise seeds, control periods — at one fidelity and number of iterations, as a full grid or a
seeded random sample of it. Each cell is one learning run of one task; its digest is taken over
its resolved inputs (the task file and its tables, the robot's error sources or the station's
resolved scenario and reference, the tuned baseline's values), so a resumed sweep skips exactly
the cells whose inputs it has already run. Loaded with Drake's `yaml_load_typed`; a bad spec is
one line naming the file and the field (TaskError).
"""

# No `from __future__ import annotations` here: yaml_load_typed needs real field types.
import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump_typed

from station.baselines import STATION_ROBOT, tuned_baseline
from station.experiment import (
    REDUCED,
    SIMULATED,
    STATION,
    Job,
    job_reference_path,
    resolve_scenario,
    station_job,
)
from station.families import Family, FamilyFile, MemberChange, load_family
from station.tasks import TaskError, load_task, load_yaml_file, task_names, trial_ticks
from station.tuning import TUNING_SEED_OFFSET
from systems.learners.registry import ALL_METHODS, METHODS, TUNED_METHODS

#: The robot of a sweep without a family: the task's default preset (reduced), the station as
#: its scenario file has it (station).
NOMINAL = "nominal"


@dataclass
class Sample:
    """A seeded random sample of the grid: `count` cells (0: the whole grid)."""

    count: int = 0
    seed: int = 0


@dataclass
class SweepSpec:
    """Schema of a sweep file. Empty lists take the defaults: every shipped task, every method of
    the fidelity, every member of the family."""

    fidelity: str = REDUCED
    iterations: int = 30
    control_periods_s: list[float] = field(default_factory=lambda: [0.008])
    tasks: list[str] = field(default_factory=list)
    methods: list[str] = field(default_factory=list)
    family: str = ""
    #: Robots given inline, as a family file lists them (reduced `members`, station
    #: `scenario_overrides`); added to the family's.
    members: dict[str, MemberChange] = field(default_factory=dict)
    scenario_overrides: dict[str, str] = field(default_factory=dict)
    #: A subset of the robots (default: all of them).
    robots: list[str] = field(default_factory=list)
    seeds: list[int] = field(default_factory=lambda: [0])
    sample: Sample = field(default_factory=Sample)


@dataclass(frozen=True)
class Cell:
    """One run of a sweep: the axis values and the job that runs them."""

    task: str
    method: str
    robot: str
    seed: int
    control_period_s: float
    fidelity: str
    iterations: int
    digest: str
    job: Job = field(compare=False, repr=False)

    def axes(self) -> dict[str, object]:
        return {
            "task": self.task, "method": self.method, "robot": self.robot, "seed": self.seed,
            "control_period_s": self.control_period_s, "fidelity": self.fidelity,
            "iterations": self.iterations,
        }  # fmt: skip


def _fail(path: Path, name: str, problem: str) -> TaskError:
    return TaskError(f"{path}: {name}: {problem}")


def _robots(spec: SweepSpec, path: Path) -> Family:
    """The family the cells run on: the spec's family file, its inline members, or the nominal
    robot alone."""
    inline = FamilyFile(members=spec.members, scenario_overrides=spec.scenario_overrides)
    family = load_family(spec.family) if spec.family else None
    members = {
        name: {k: v for k, v in dataclasses.asdict(change).items() if v is not None}
        for name, change in inline.members.items()
    }
    overrides = dict(inline.scenario_overrides)
    if family is not None:
        members = {**family.members, **members}
        overrides = {**family.overrides, **overrides}
    if spec.fidelity == REDUCED and overrides:
        raise _fail(path, "scenario_overrides", "station robots, not for fidelity reduced")
    if spec.fidelity == STATION and members:
        raise _fail(path, "members", "reduced robots, not for fidelity station (use"
                    " scenario_overrides)")  # fmt: skip
    if not members and not overrides:
        # No robots named: the task's own (None: not a member, its default preset; "" no override).
        members, overrides = (
            ({NOMINAL: None}, {}) if spec.fidelity == REDUCED else ({}, {NOMINAL: ""})
        )
    chosen = Family(path.stem, members, path, overrides)
    unknown = [r for r in spec.robots if r not in chosen.robots]
    if unknown:
        raise _fail(path, "robots", f"unknown {', '.join(unknown)}; accepted: "
                    f"{', '.join(chosen.robots)}")  # fmt: skip
    if spec.robots:
        chosen.members = {r: v for r, v in chosen.members.items() if r in spec.robots}
        chosen.overrides = {r: v for r, v in chosen.overrides.items() if r in spec.robots}
    return chosen


def validate_spec(spec: SweepSpec, path: Path) -> None:
    if spec.fidelity not in SIMULATED:
        raise _fail(path, "fidelity", f"got {spec.fidelity!r}, accepted {', '.join(SIMULATED)}")
    if not (isinstance(spec.iterations, int) and 1 <= spec.iterations <= 100000):
        raise _fail(path, "iterations", f"got {spec.iterations!r}, accepted an int 1-100000")
    if not spec.control_periods_s:
        raise _fail(path, "control_periods_s", "empty; accepted a list of periods (s)")
    for period in spec.control_periods_s:
        if not (math.isfinite(period) and period > 0):
            raise _fail(path, "control_periods_s", f"got {period!r}, accepted numbers > 0 (s)")
    accepted = ALL_METHODS if spec.fidelity == REDUCED else [*METHODS, "admittance_tuned"]
    unknown = [m for m in spec.methods if m not in accepted]
    if unknown:
        raise _fail(
            path, "methods", f"unknown {', '.join(unknown)}; accepted: {', '.join(accepted)}"
        )
    if not spec.seeds:
        raise _fail(path, "seeds", "empty; accepted a list of ints")
    tuning = [s for s in spec.seeds if not 0 <= s < TUNING_SEED_OFFSET]
    if tuning:
        raise _fail(path, "seeds", f"got {tuning}; accepted ints 0-{TUNING_SEED_OFFSET - 1} (the"
                    " tuned baselines were tuned on the seeds from there on)")  # fmt: skip
    if spec.sample.count < 0:
        raise _fail(path, "sample.count", f"got {spec.sample.count}, accepted an int >= 0")


def load_spec(path: Path) -> SweepSpec:
    """Load and validate a sweep file; TaskError in one line on any problem."""
    if not path.is_file():
        raise TaskError(f"{path}: sweep file not found")
    spec = load_yaml_file(path, SweepSpec)
    validate_spec(spec, path)
    return spec


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _array_sha(values: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(values, dtype=float).tobytes()).hexdigest()


def _digest(inputs: dict) -> str:
    text = json.dumps(inputs, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _memo(memo: dict, key: tuple, make):
    """make() once per key of one expansion (files are read and checked once, not per cell)."""
    if key not in memo:
        memo[key] = make()
    return memo[key]


def _reduced_cell(spec, family, memo, task_name, method, robot, seed, dt) -> Cell:
    # The nominal robot of a sweep without robots (no changes: None) is the task's default preset.
    preset = None if family.members[robot] is None else robot
    robot_task = _memo(memo, (task_name, preset), lambda: load_task(task_name, preset, family))
    errors = dataclasses.replace(robot_task.errors, noise_seed=seed)
    task = dataclasses.replace(robot_task, errors=errors)
    trial_ticks(task.duration_s, dt, f"control_periods_s ({task.name})")
    tuned = None
    if method in TUNED_METHODS:
        tuned = _memo(memo, (task_name, preset, method, dt),
                      lambda: tuned_baseline(robot_task, method, dt))  # fmt: skip
    inputs = {
        "task_file": _memo(memo, ("sha", task.source), lambda: _sha(task.source)),
        "errors": dataclasses.asdict(task.errors),
        "reference": _array_sha(task.reference_table), "profile": _array_sha(task.profile),
        "tuned": None if tuned is None else (tuned.u.tolist(), repr(tuned.cfdl)),
    }  # fmt: skip
    job = Job(task.name, method, spec.iterations, dt, robot, REDUCED, resolved=task, tuned=tuned)
    return _cell(spec, task.name, method, robot, seed, dt, inputs, job)


def _station_cell(spec, family, memo, task_name, method, robot, seed, dt) -> Cell:
    scenario, source = resolve_scenario(task_name, family.overrides[robot], task_name, dt, seed)
    job = station_job(scenario, source, method, spec.iterations, robot)
    task = load_task(task_name)
    if method in TUNED_METHODS:
        job.tuned = tuned_baseline(task, method, dt, STATION_ROBOT)
    inputs = {
        "scenario": yaml_dump_typed(scenario), "reference": _sha(job_reference_path(job)),
        "task_file": _sha(task.source),
        "tuned": None if job.tuned is None else job.tuned.u.tolist(),
    }  # fmt: skip
    return _cell(spec, task_name, method, robot, seed, dt, inputs, job)


def _cell(spec, task, method, robot, seed, dt, inputs: dict, job: Job) -> Cell:
    axes = {"task": task, "method": method, "robot": robot, "seed": seed, "dt": dt,
            "fidelity": spec.fidelity, "iterations": spec.iterations}  # fmt: skip
    return Cell(task, method, robot, seed, dt, spec.fidelity, spec.iterations,
                _digest({**axes, **inputs}), job)  # fmt: skip


def expand(spec: SweepSpec, path: Path) -> list[Cell]:
    """Every cell of the spec (or its seeded sample), in grid order; TaskError for a task,
    robot, period or baseline that cannot run (before anything does)."""
    family = _robots(spec, path)
    tasks = spec.tasks or task_names()
    default = ALL_METHODS if spec.fidelity == REDUCED else [*METHODS, "admittance_tuned"]
    make = _reduced_cell if spec.fidelity == REDUCED else _station_cell
    grid = [
        (task, method, robot, seed, dt)
        for dt in spec.control_periods_s
        for task in tasks
        for robot in family.robots
        for seed in spec.seeds
        for method in spec.methods or default
    ]
    if spec.sample.count and spec.sample.count < len(grid):
        rng = np.random.default_rng(spec.sample.seed)
        picked = np.sort(rng.choice(len(grid), size=spec.sample.count, replace=False))
        grid = [grid[i] for i in picked]
    memo: dict = {}
    return [make(spec, family, memo, *point) for point in grid]
