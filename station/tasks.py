"""Task definitions: `models/tasks/<task>.yaml` plus its CSV reference and environment profile.

A task is data only; adding one needs new files, no code. The YAML is loaded with Drake's
`yaml_load_typed` into the dataclasses below and validated; any problem raises TaskError with a
one-line message naming the file, the field and what is accepted (the apps turn it into exit 2).

CSV files (comma-separated, one header line):
- reference: `t_s, v, x, f` — the demonstration r(t), strictly increasing time from 0; it is
  resampled to the control period by linear interpolation.
- profile: `position, force` — the environment's resistance F(x) >= 0 for the reduced model,
  strictly increasing position.
"""

# No `from __future__ import annotations` here: yaml_load_typed needs real field types.
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from station.yaml_errors import YAML_ERRORS, load_typed, yaml_error_line
from systems.admittance import parameters_from_mbk
from systems.reduced_plant import (
    LAGGED,
    PAPER,
    REACTION,
    VELOCITY_FORMS,
    ReducedPlantConfig,
)

if TYPE_CHECKING:
    from station.families import Family

TASKS_DIR = Path(__file__).resolve().parent.parent / "models" / "tasks"
AXIS_KINDS = ("translation", "rotation")
MAX_DEAD_TIME_TICKS = 10
#: Ticks a trial must have for a control period to make sense (the learners identify a servo and
#: a stiffness profile from one trial) and may have (the lifted models are ticks x ticks).
MIN_TRIAL_TICKS = 10
MAX_TRIAL_TICKS = 5000


def trial_ticks(duration_s: float, dt: float, where: str) -> int:
    """The control ticks of a trial of `duration_s` at period `dt` (the nearest whole number:
    `rounding_note` says when that is not the duration); TaskError naming `where` (the flag or
    field that set dt) unless dt is finite and leaves between MIN_TRIAL_TICKS and
    MAX_TRIAL_TICKS ticks."""
    if not (math.isfinite(dt) and dt > 0.0):
        raise TaskError(f"{where}: got {dt}, accepted a finite number > 0 (s)")
    n = int(round(duration_s / dt))
    if n < MIN_TRIAL_TICKS:
        raise TaskError(
            f"{where}: got {dt:g} s, {n} ticks of the {duration_s:g} s trial; accepted at most"
            f" {duration_s / MIN_TRIAL_TICKS:g} s ({MIN_TRIAL_TICKS} ticks or more)"
        )
    if n > MAX_TRIAL_TICKS:
        raise TaskError(
            f"{where}: got {dt:g} s, {n} ticks of the {duration_s:g} s trial; accepted at least"
            f" {duration_s / MAX_TRIAL_TICKS:g} s (at most {MAX_TRIAL_TICKS} ticks: the learners'"
            " lifted models grow as the ticks squared)"
        )
    return n


def rounding_note(name: str, duration_s: float, dt: float) -> str:
    """'' if `dt` divides the trial, else what the trial becomes (its whole number of ticks)."""
    n = int(round(duration_s / dt))
    if math.isclose(n * dt, duration_s, rel_tol=1e-6):
        return ""
    return (f"{dt:g} s does not divide {name}'s {duration_s:g} s trial: it runs {n} ticks"
            f" ({n * dt:g} s)")  # fmt: skip


class TaskError(ValueError):
    """A task file problem, phrased for the user: '<file>: <field>: <what is accepted>'."""


@dataclass
class Axis:
    kind: str = ""
    position_unit: str = ""
    force_unit: str = ""


@dataclass
class InitialParameters:
    """Table I: admittance inertia m, damping b, stiffness k (SI or rotational units)."""

    m: float = math.nan
    b: float = math.nan
    k: float = math.nan


@dataclass
class ErrorSources:
    """What makes learning meaningful in the reduced model (all configurable per preset; the
    fields are those of systems/reduced_plant.py's ReducedPlantConfig)."""

    lag_time_constant_s: float = math.nan
    force_noise_fraction_of_peak: float = math.nan
    noise_seed: int = 0
    initial_offset: float = 0.0
    stiffness_mismatch: float = 0.0
    force_sign: str = REACTION
    dead_time_ticks: int = 0
    velocity_form: str = LAGGED
    stiffness_variation: float = 0.0
    #: A stop `hard_stop_margin` × the stroke beyond the demonstration's deepest point, as stiff
    #: as the factor times the profile's steepest slope (factor 0: no stop).
    hard_stop_stiffness_factor: float = 0.0
    hard_stop_margin: float = 0.05


@dataclass
class PaperRow:
    """The paper's Table II values for one method: position and force RMSE (or MDR)."""

    position: float = math.nan
    force: float = math.nan


@dataclass
class TaskFile:
    """Schema of models/tasks/<task>.yaml."""

    name: str = ""
    description: str = ""
    axis: Axis = field(default_factory=Axis)
    control_period_s: float = 0.008
    duration_s: float = math.nan
    initial_parameters: InitialParameters = field(default_factory=InitialParameters)
    reference_csv: str = ""
    profile_csv: str = ""
    default_preset: str = "paper"
    presets: dict[str, ErrorSources] = field(default_factory=dict)
    paper_table2: dict[str, PaperRow] = field(default_factory=dict)


@dataclass
class Task:
    """A loaded, validated task with one error-source preset selected."""

    name: str
    description: str
    axis: Axis
    control_period_s: float
    duration_s: float
    initial_parameters: InitialParameters
    reference_table: np.ndarray  # (m, 4): t_s, v, x, f
    profile: np.ndarray  # (p, 2): position, force
    preset_name: str
    errors: ErrorSources
    #: The file's preset the errors start from (preset_name itself, or the default preset a
    #: family member changes).
    base_preset: str
    paper_table2: dict[str, PaperRow]
    source: Path

    @property
    def u0(self) -> np.ndarray:
        p = self.initial_parameters
        return parameters_from_mbk(p.m, p.b, p.k)

    def n_steps(self, dt: float) -> int:
        return int(round(self.duration_s / dt))

    def reference(self, dt: float) -> np.ndarray:
        """r(t_i), i = 0..n, (n + 1, 3) [v_r, x_r, f_r], resampled at the control period. Under
        the paper's sign (f = +F(x)) the demonstration's force is flipped with the environment's,
        so that the reference fits the environment under either convention."""
        t = np.arange(self.n_steps(dt) + 1) * dt
        table = self.reference_table
        samples = np.column_stack([np.interp(t, table[:, 0], table[:, c]) for c in (1, 2, 3)])
        if self.errors.force_sign == PAPER:
            samples[:, 2] *= -1.0
        return samples

    def peak_force(self) -> float:
        return float(np.max(np.abs(self.reference_table[:, 3])))

    def plant_config(self, dt: float) -> ReducedPlantConfig:
        e = self.errors
        return ReducedPlantConfig(
            control_period_s=dt,
            profile_position=self.profile[:, 0].tolist(),
            profile_force=self.profile[:, 1].tolist(),
            lag_time_constant_s=e.lag_time_constant_s,
            force_noise_std=e.force_noise_fraction_of_peak * self.peak_force(),
            noise_seed=e.noise_seed,
            initial_offset=e.initial_offset,
            stiffness_mismatch=e.stiffness_mismatch,
            force_sign=e.force_sign,
            dead_time_ticks=e.dead_time_ticks,
            velocity_form=e.velocity_form,
            stiffness_variation=e.stiffness_variation,
            **self._hard_stop(),
        )

    def _hard_stop(self) -> dict[str, float]:
        """The plant's hard stop from the preset's margin and factor (see ErrorSources)."""
        if self.errors.hard_stop_stiffness_factor <= 0.0:
            return {}
        depth = self.reference_table[:, 2]
        slopes = np.diff(self.profile[:, 1]) / np.diff(self.profile[:, 0])
        return {
            "hard_stop_position": float(
                depth.max() + self.errors.hard_stop_margin * (depth.max() - depth.min())
            ),
            "hard_stop_stiffness": float(
                self.errors.hard_stop_stiffness_factor * np.max(np.abs(slopes))
            ),
        }


def shipped_names(directory: Path) -> list[str]:
    """The names of the YAML files in `directory` (what a bare name may be), sorted."""
    return sorted(p.stem for p in directory.glob("*.yaml"))


def task_names() -> list[str]:
    return shipped_names(TASKS_DIR)


def named_or_path(name_or_path: str | Path, directory: Path) -> Path:
    """`directory/<name>.yaml` for a bare name; a path (a YAML suffix or a folder in it) as
    given, refused in one line unless it ends in .yaml or .yml."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml"):
        return path
    if len(path.parts) > 1:
        names = ", ".join(shipped_names(directory))
        raise TaskError(f"{path}: not a .yaml or .yml file (or a shipped name: {names})")
    return directory / f"{name_or_path}.yaml"


def resolve_task_path(name_or_path: str | Path) -> Path:
    return named_or_path(name_or_path, TASKS_DIR)


def load_yaml_file(path: Path, schema: type) -> object:
    """A YAML data file loaded into `schema` (yaml_load_typed); TaskError in one line naming
    the file and the first field that does not fit."""
    text = None
    try:
        text = path.read_text()
        return load_typed(schema, text)
    except YAML_ERRORS as error:
        raise TaskError(f"{path}: {yaml_error_line(error, schema, text)}") from None


def _fail(path: Path, field_name: str, problem: str) -> TaskError:
    return TaskError(f"{path}: {field_name}: {problem}")


def load_csv_table(path: Path, columns: list[str], field_name: str) -> np.ndarray:
    """A validated numeric CSV: the header, finite values, strictly increasing first column."""
    if not path.is_file():
        raise _fail(path, field_name, "file not found (a CSV path relative to the task file)")
    try:
        with path.open() as stream:
            header = [h.strip() for h in stream.readline().split(",")]
            data = np.loadtxt(stream, delimiter=",", ndmin=2)
    except ValueError as error:
        raise _fail(path, field_name, f"not a numeric CSV ({error})") from None
    if header != columns:
        raise _fail(
            path, "header", f"expected columns {', '.join(columns)}, got {', '.join(header)}"
        )
    if data.shape[0] < 2 or data.shape[1] != len(columns):
        raise _fail(path, field_name, f"needs >= 2 rows of {len(columns)} values")
    bad = np.argwhere(~np.isfinite(data))
    if len(bad):
        row, col = bad[0]
        raise _fail(path, columns[col], f"row {row + 2} is not a finite number")
    steps = np.diff(data[:, 0])
    if np.any(steps <= 0.0):
        row = int(np.argmax(steps <= 0.0)) + 3
        raise _fail(path, columns[0], f"must be strictly increasing (row {row})")
    return data


def _check_positive(path: Path, field_name: str, value: float, allow_zero: bool = False) -> None:
    ok = math.isfinite(value) and (value >= 0.0 if allow_zero else value > 0.0)
    if not ok:
        accepted = "a finite number >= 0" if allow_zero else "a finite number > 0"
        raise _fail(path, field_name, f"got {value}, accepted {accepted}")


def _check_errors(path: Path, where: str, errors: ErrorSources) -> None:
    """Each error source within what the reduced plant accepts (TaskError naming the field)."""
    _check_positive(path, f"{where}.lag_time_constant_s", errors.lag_time_constant_s, True)
    _check_positive(
        path, f"{where}.force_noise_fraction_of_peak", errors.force_noise_fraction_of_peak, True
    )
    if not (math.isfinite(errors.initial_offset) and math.isfinite(errors.stiffness_mismatch)):
        raise _fail(path, where, "initial_offset and stiffness_mismatch must be finite")
    if not errors.stiffness_mismatch > -1.0:
        raise _fail(path, f"{where}.stiffness_mismatch", "accepted a fraction > -1")
    if errors.force_sign not in (REACTION, PAPER):
        raise _fail(path, f"{where}.force_sign", f"accepted {REACTION}, {PAPER}")
    if not 0 <= errors.dead_time_ticks <= MAX_DEAD_TIME_TICKS:
        raise _fail(
            path, f"{where}.dead_time_ticks", f"got {errors.dead_time_ticks}, accepted 0 to "
            f"{MAX_DEAD_TIME_TICKS} control ticks"
        )  # fmt: skip
    if errors.velocity_form not in VELOCITY_FORMS:
        raise _fail(path, f"{where}.velocity_form", f"accepted {', '.join(VELOCITY_FORMS)}")
    if not 0.0 <= errors.stiffness_variation < 1.0:
        raise _fail(path, f"{where}.stiffness_variation", "accepted a fraction in [0, 1)")
    for name in ("hard_stop_stiffness_factor", "hard_stop_margin"):
        _check_positive(path, f"{where}.{name}", getattr(errors, name), True)


def load_task(
    name_or_path: str | Path, preset: str | None = None, family: "Family | None" = None
) -> Task:
    """Load and validate a task file; raises TaskError on any problem. preset: one of the
    file's presets or, with a `family` (station/families.py), one of its members, applied over
    the file's default preset (a preset of the file's own wins)."""
    path = resolve_task_path(name_or_path)
    if not path.is_file():
        known = ", ".join(task_names())
        raise TaskError(f"{path}: task file not found (known tasks: {known})")
    spec = load_yaml_file(path, TaskFile)
    if not spec.name:
        raise _fail(path, "name", "missing (a task name)")
    if spec.axis.kind not in AXIS_KINDS:
        raise _fail(path, "axis.kind", f"got {spec.axis.kind!r}, accepted {', '.join(AXIS_KINDS)}")
    for unit in ("position_unit", "force_unit"):
        if not getattr(spec.axis, unit):
            raise _fail(path, f"axis.{unit}", "missing (e.g. m and N, or rad and N*m)")
    _check_positive(path, "control_period_s", spec.control_period_s)
    _check_positive(path, "duration_s", spec.duration_s)
    for name in ("m", "b", "k"):
        value = getattr(spec.initial_parameters, name)
        _check_positive(path, f"initial_parameters.{name}", value, allow_zero=name != "m")
    for csv_field in ("reference_csv", "profile_csv"):
        if not getattr(spec, csv_field):
            raise _fail(path, csv_field, "missing (a CSV file next to the task file)")
    if spec.default_preset not in spec.presets:
        accepted = ", ".join(spec.presets) or "none defined"
        raise _fail(
            path, "default_preset", f"no preset {spec.default_preset!r} (accepted: {accepted})"
        )
    chosen = preset or spec.default_preset
    if chosen in spec.presets:
        errors, where, base = spec.presets[chosen], f"presets.{chosen}", chosen
    elif family is not None and chosen in family.members:
        errors = family.apply(chosen, spec.presets[spec.default_preset])
        where = f"{family.source}: members.{chosen} over presets.{spec.default_preset}"
        base = spec.default_preset
    else:
        accepted = ", ".join([*spec.presets, *(family.members if family else [])])
        raise _fail(path, "presets", f"no preset {chosen!r} (accepted: {accepted})")
    _check_errors(path, where, errors)
    reference = load_csv_table(
        path.parent / spec.reference_csv, ["t_s", "v", "x", "f"], "reference_csv"
    )
    profile = load_csv_table(path.parent / spec.profile_csv, ["position", "force"], "profile_csv")
    if reference[0, 0] != 0.0 or reference[-1, 0] < spec.duration_s - 1e-9:
        raise _fail(
            path.parent / spec.reference_csv,
            "t_s",
            f"must start at 0 and reach duration_s = {spec.duration_s}",
        )
    return Task(
        name=spec.name,
        description=spec.description,
        axis=spec.axis,
        control_period_s=spec.control_period_s,
        duration_s=spec.duration_s,
        initial_parameters=spec.initial_parameters,
        reference_table=reference,
        profile=profile,
        preset_name=chosen,
        errors=errors,
        base_preset=base,
        paper_table2=spec.paper_table2,
        source=path,
    )
