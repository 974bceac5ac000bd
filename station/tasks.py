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
import dataclasses
import math
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from pydrake.common.yaml import yaml_load_typed

from systems.admittance import parameters_from_mbk
from systems.reduced_plant import PAPER, REACTION, ReducedPlantConfig

TASKS_DIR = Path(__file__).resolve().parent.parent / "models" / "tasks"
AXIS_KINDS = ("translation", "rotation")


class TaskError(ValueError):
    """A task file problem, phrased for the user: '<file>: <field>: <what is accepted>'."""


#: What yaml_load_typed raises for a user's bad YAML: Drake's schema errors, and PyYAML's syntax
#: errors (a missing bracket in a file or an --override), which are neither of those.
YAML_ERRORS = (RuntimeError, ValueError, yaml.YAMLError)


def yaml_error_line(
    error: BaseException, schema: type | None = None, text: str | None = None, prefix: str = ""
) -> str:
    """A YAML load error as one line: a syntax error's problem and where, else its first line.

    Given the `schema` and the YAML `text` that was loaded, an unknown field is named with its
    section (`prefix` before it) and the fields accepted there: Drake's message names only the
    key, which for a `{robot_ip:10.0.0.3}` (no space after the colon) is the whole pair."""
    mark = getattr(error, "problem_mark", None)
    if isinstance(error, yaml.MarkedYAMLError) and mark is not None:
        return f"YAML syntax: {error.problem} at line {mark.line + 1}, column {mark.column + 1}"
    message = str(error).strip()
    if schema is not None and text is not None and _UNKNOWN_FIELDS.search(message):
        found = unknown_field_line(schema, text, prefix)
        if found:
            return found
    return message.splitlines()[0] if message else type(error).__name__


_UNKNOWN_FIELDS = re.compile(r"The fields \[.*\] were unknown to the schema")


@dataclass
class _Tagged:
    """A `!Tag value` node of YAML text, kept so that the tag can choose a union's variant."""

    tag: str
    value: object


class _TagTolerantLoader(yaml.SafeLoader):
    """PyYAML's safe loader that reads any `!Tag` node as _Tagged instead of refusing it."""


def _construct_tagged(loader: yaml.SafeLoader, tag: str, node: yaml.Node) -> _Tagged:
    if isinstance(node, yaml.MappingNode):
        return _Tagged(tag, loader.construct_mapping(node, deep=True))
    if isinstance(node, yaml.SequenceNode):
        return _Tagged(tag, loader.construct_sequence(node, deep=True))
    return _Tagged(tag, loader.construct_scalar(node))


_TagTolerantLoader.add_multi_constructor("!", _construct_tagged)


def _dataclass_of(hint: object, tag: str | None) -> type | None:
    """The dataclass a value of the field type `hint` is read into (a union's variant chosen by
    its tag, else its first, as yaml_load_typed does); None for any other type."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(hint) if a is not type(None)]
        named = [a for a in options if getattr(a, "__name__", None) == tag]
        return _dataclass_of((named or options)[0], None) if options else None
    return hint if isinstance(hint, type) and dataclasses.is_dataclass(hint) else None


def _first_unknown(schema: type, data: object, path: str) -> tuple[str, object, type] | None:
    """(dotted path of its section, the key, the section's dataclass) of the first key of
    `data` that `schema` lacks."""
    if isinstance(data, _Tagged):
        data = data.value
    if not isinstance(data, dict):
        return None
    hints = typing.get_type_hints(schema)
    for key, value in data.items():
        if key not in hints:
            return path, key, schema
        tag = value.tag if isinstance(value, _Tagged) else None
        hint = hints[key]
        origin, args = typing.get_origin(hint), typing.get_args(hint)
        if origin is list and isinstance(value, list) and args:
            nested = [(f"{path}{key}[{i}].", v) for i, v in enumerate(value)]
            item_schema = _dataclass_of(args[0], None)
        elif origin is dict and isinstance(value, dict) and len(args) == 2:
            nested = [(f"{path}{key}.{k}.", v) for k, v in value.items()]
            item_schema = _dataclass_of(args[1], None)
        else:
            nested, item_schema = [(f"{path}{key}.", value)], _dataclass_of(hint, tag)
        if item_schema is None:
            continue
        for where, v in nested:
            found = _first_unknown(item_schema, v, where)
            if found:
                return found
    return None


def unknown_field_line(schema: type, text: str, prefix: str = "") -> str | None:
    """'<section>.<key>: unknown field; accepted: <fields>' for the first key of the YAML `text`
    that the dataclass `schema` does not have; None if there is none (or the text is not YAML)."""
    try:
        data = yaml.load(text, Loader=_TagTolerantLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError:
        return None
    found = _first_unknown(schema, data, prefix)
    if found is None:
        return None
    path, key, owner = found
    accepted = ", ".join(f.name for f in dataclasses.fields(owner))
    hint = "; YAML needs a space after each colon (key: value)" if ":" in str(key) else ""
    return f"{path}{key}: unknown field; accepted: {accepted}{hint}"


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
    """What makes learning meaningful in the reduced model (all configurable per preset)."""

    lag_time_constant_s: float = math.nan
    force_noise_fraction_of_peak: float = math.nan
    noise_seed: int = 0
    initial_offset: float = 0.0
    stiffness_mismatch: float = 0.0
    force_sign: str = REACTION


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
    paper_table2: dict[str, PaperRow]
    source: Path

    @property
    def u0(self) -> np.ndarray:
        p = self.initial_parameters
        return parameters_from_mbk(p.m, p.b, p.k)

    def n_steps(self, dt: float) -> int:
        return int(round(self.duration_s / dt))

    def reference(self, dt: float) -> np.ndarray:
        """r(t_i), i = 0..n, (n + 1, 3) [v_r, x_r, f_r], resampled at the control period."""
        t = np.arange(self.n_steps(dt) + 1) * dt
        table = self.reference_table
        return np.column_stack([np.interp(t, table[:, 0], table[:, c]) for c in (1, 2, 3)])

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
        )


def task_names() -> list[str]:
    return sorted(p.stem for p in TASKS_DIR.glob("*.yaml"))


def resolve_task_path(name_or_path: str | Path) -> Path:
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml"):
        return path
    return TASKS_DIR / f"{name_or_path}.yaml"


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


def load_task(name_or_path: str | Path, preset: str | None = None) -> Task:
    """Load and validate a task file; raises TaskError on any problem."""
    path = resolve_task_path(name_or_path)
    if not path.is_file():
        known = ", ".join(task_names())
        raise TaskError(f"{path}: task file not found (known tasks: {known})")
    try:
        spec = yaml_load_typed(schema=TaskFile, filename=str(path))
    except YAML_ERRORS as error:
        raise TaskError(f"{path}: {yaml_error_line(error, TaskFile, path.read_text())}") from None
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
    chosen = preset or spec.default_preset
    if chosen not in spec.presets:
        accepted = ", ".join(spec.presets) or "none defined"
        raise _fail(path, "presets", f"no preset {chosen!r} (accepted: {accepted})")
    errors = spec.presets[chosen]
    where = f"presets.{chosen}"
    _check_positive(path, f"{where}.lag_time_constant_s", errors.lag_time_constant_s, True)
    _check_positive(
        path, f"{where}.force_noise_fraction_of_peak", errors.force_noise_fraction_of_peak, True
    )
    if not (math.isfinite(errors.initial_offset) and math.isfinite(errors.stiffness_mismatch)):
        raise _fail(path, where, "initial_offset and stiffness_mismatch must be finite")
    if errors.force_sign not in (REACTION, PAPER):
        raise _fail(path, f"{where}.force_sign", f"accepted {REACTION}, {PAPER}")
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
        paper_table2=spec.paper_table2,
        source=path,
    )
