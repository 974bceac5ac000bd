"""Families of robots as data: named changes to a task's robot, one file per family.

A reduced family (`models/families/<name>.yaml`, or any path) lists `members`, each a change of
some fields of a task's `ErrorSources` (station/tasks.py) applied over the task's default
preset, so one family serves every task: e.g. `lag_250ms: {lag_time_constant_s: 0.25}`.
`load_task(..., preset=MEMBER, family=...)` resolves a member like a preset; a task's own preset
of the same name wins. A station family lists `scenario_overrides` instead: each member a YAML
override of the task's station scenario (station/scenario.py), as `--override` takes it, and
may name in `scenario_references` a directory of references recorded on a member
(`<task>_reference.csv`, by apps.record_reference with the member's override; relative to the
family file), which the member's jobs then track instead of the shipped ones. Loaded with
Drake's `yaml_load_typed`; a bad file is one line naming it and the field.
"""

# No `from __future__ import annotations` here: yaml_load_typed needs real field types.
import dataclasses
import typing
from dataclasses import dataclass, field
from pathlib import Path

from station.tasks import ErrorSources, TaskError, load_yaml_file, named_or_path, shipped_names

FAMILIES_DIR = Path(__file__).resolve().parent.parent / "models" / "families"

#: A member: every ErrorSources field optional, None keeping the task preset's value.
MemberChange = dataclasses.make_dataclass(
    "MemberChange",
    [(f.name, typing.Optional[f.type], None) for f in dataclasses.fields(ErrorSources)],  # noqa: UP045
)


@dataclass
class FamilyFile:
    """Schema of models/families/<family>.yaml."""

    description: str = ""
    members: dict[str, MemberChange] = field(default_factory=dict)
    scenario_overrides: dict[str, str] = field(default_factory=dict)
    scenario_references: dict[str, str] = field(default_factory=dict)


@dataclass
class Family:
    """A loaded family: its members' changes by name, in the file's order (a reduced family's
    `members`, or a station family's `overrides`), and the station members' own reference
    directories (`references`, absent for a member that tracks the shipped references)."""

    name: str
    members: dict[str, dict[str, object]]
    source: Path
    overrides: dict[str, str] = field(default_factory=dict)
    references: dict[str, Path] = field(default_factory=dict)

    @property
    def robots(self) -> list[str]:
        return list(self.members or self.overrides)

    def apply(self, member: str, errors: ErrorSources) -> ErrorSources:
        """`errors` with the member's fields changed."""
        return dataclasses.replace(errors, **self.members[member])


def family_names() -> list[str]:
    return shipped_names(FAMILIES_DIR)


def load_family(name_or_path: str | Path) -> Family:
    """Load a family file (a shipped name or a path); TaskError with one line on any problem."""
    path = named_or_path(name_or_path, FAMILIES_DIR)
    if not path.is_file():
        raise TaskError(
            f"{path}: family file not found (shipped families: {', '.join(family_names())})"
        )
    spec = load_yaml_file(path, FamilyFile)
    if bool(spec.members) == bool(spec.scenario_overrides):
        raise TaskError(
            f"{path}: members: list either members (reduced changes) or scenario_overrides"
            " (station), one of them"
        )
    members = {
        name: {k: v for k, v in dataclasses.asdict(change).items() if v is not None}
        for name, change in spec.members.items()
    }
    references = {}
    for member, directory in spec.scenario_references.items():
        where = f"{path}: scenario_references: {member}"
        if member not in spec.scenario_overrides:
            names = ", ".join(spec.scenario_overrides)
            raise TaskError(f"{where}: not a member (members: {names})")
        references[member] = (path.parent / directory).resolve()
        if not references[member].is_dir():
            raise TaskError(f"{where}: {directory} is not a directory (relative to the file)")
    return Family(path.stem, members, path, dict(spec.scenario_overrides), references)
