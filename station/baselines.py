"""Tuned baselines as data: what a practitioner would tune on the robot instead of learning.

`models/tasks/baselines/<task>.yaml` (a folder `baselines/` beside the task file) holds per
control period and per robot (the task's preset or family member it was tuned on) the constant
admittance m, b, k found by a global search and the CFDL-MFAC settings tuned from it
(station/tuning.py). The file is written only by `python -m apps.tune_baselines`, which records
its command in it; the methods `admittance_tuned` and `cfdl_mfac_tuned` read it, and refuse in
one line (naming the command that would tune it) a robot or a period it has no entry for.
"""

# No `from __future__ import annotations` here: yaml_load_typed needs real field types.
import math
from dataclasses import dataclass, field
from pathlib import Path

from pydrake.common.yaml import yaml_dump_typed

from station.files import replace_atomically
from station.tasks import Task, TaskError, load_yaml_file
from systems.admittance import parameters_from_mbk
from systems.learners.cfdl_mfac import CfdlMfacConfig
from systems.learners.registry import TunedBaseline


@dataclass
class TunedAdmittance:
    """A constant admittance and its tuning cost (mean over position and force of the RMSE
    over Table I's, on the tuning seeds)."""

    m: float = math.nan
    b: float = math.nan
    k: float = math.nan
    cost: float = math.nan
    evaluations: int = 0


@dataclass
class TunedCfdl:
    """CFDL-MFAC's tuned settings (systems/learners/cfdl_mfac.py) and its tuning cost (the
    same measure, at the last of `iterations` trials from the tuned admittance)."""

    eta: float = math.nan
    rho: float = math.nan
    lam: float = math.nan
    mu: float = math.nan
    epsilon: float = math.nan
    phi0: float = math.nan
    iterations: int = 0
    cost: float = math.nan
    evaluations: int = 0


@dataclass
class BaselinesFile:
    """Schema of models/tasks/baselines/<task>.yaml: period key -> robot -> tuned values."""

    #: The commands that wrote the entries, oldest first.
    commands: list[str] = field(default_factory=list)
    admittance_tuned: dict[str, dict[str, TunedAdmittance]] = field(default_factory=dict)
    cfdl_mfac_tuned: dict[str, dict[str, TunedCfdl]] = field(default_factory=dict)


def period_key(dt: float) -> str:
    """How a control period names its entries ('0.008')."""
    return f"{dt:g}"


def baselines_path(task: Task) -> Path:
    return task.source.parent / "baselines" / f"{task.source.stem}.yaml"


def load_baselines(path: Path) -> BaselinesFile:
    """The file's entries (none if it does not exist); TaskError in one line if it is bad."""
    if not path.is_file():
        return BaselinesFile()
    return load_yaml_file(path, BaselinesFile)


def save_baselines(path: Path, baselines: BaselinesFile) -> None:
    """Write the file atomically (a reader never sees half of it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    header = "# Tuned baselines (station/baselines.py). Written by apps/tune_baselines.py.\n"
    replace_atomically(path, (header + yaml_dump_typed(baselines)).encode())


#: The robot name of the simulated station's entries (a reduced robot is a preset's name).
STATION_ROBOT = "station"


def tune_command(task: Task, dt: float, method: str, robot: str) -> str:
    where = "--fidelity station" if robot == STATION_ROBOT else f"--presets {robot}"
    return (
        f"python -m apps.tune_baselines --tasks {task.source} --control-period {dt:g}"
        f" {where} --methods {method}"
    )


def tuned_baseline(task: Task, method: str, dt: float, robot: str | None = None) -> TunedBaseline:
    """The tuned values `method` (admittance_tuned, cfdl_mfac_tuned) runs with on a robot (by
    default the task's reduced one; STATION_ROBOT, the simulated station) at `dt`; TaskError
    naming the command that tunes them when there are none."""
    path = baselines_path(task)
    baselines = load_baselines(path)
    key = period_key(dt)
    robot = robot or task.preset_name
    admittance = baselines.admittance_tuned.get(key, {}).get(robot)
    if admittance is None:
        raise TaskError(
            f"{path}: admittance_tuned.{key}.{robot}: not tuned (run"
            f" {tune_command(task, dt, 'admittance_tuned', robot)})"
        )
    u = parameters_from_mbk(admittance.m, admittance.b, admittance.k)
    if method == "admittance_tuned":
        return TunedBaseline(u)
    # CFDL-MFAC's settings are tuned on the preset a family member changes, kept on every member.
    base = robot if robot == STATION_ROBOT else task.base_preset
    cfdl = baselines.cfdl_mfac_tuned.get(key, {}).get(base)
    if cfdl is None:
        raise TaskError(
            f"{path}: cfdl_mfac_tuned.{key}.{base}: not tuned (run"
            f" {tune_command(task, dt, 'cfdl_mfac_tuned', base)})"
        )
    return TunedBaseline(u, cfdl_config(cfdl))


def cfdl_config(tuned: TunedCfdl) -> CfdlMfacConfig:
    return CfdlMfacConfig(
        eta=tuned.eta,
        rho=tuned.rho,
        lam=tuned.lam,
        mu=tuned.mu,
        epsilon=tuned.epsilon,
        phi0=tuned.phi0,
    )
