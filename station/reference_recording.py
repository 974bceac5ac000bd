"""Which scenario a station reference was recorded with, and whether a run may use it.

A station reference (`apps.record_reference`) is a demonstration: the task's stroke played in
position control on the station of one scenario. It fits only runs that play the same stroke
against the same switch: so `record_reference` writes the resolved scenario next to the CSV
(`<name>.scenario.yaml`, `write_recording`), and before a run uses a reference `check_reference`
compares the fields that decide the stroke and the switch's force law (`REFERENCE_FIELDS`: the
task, the switch preset, the task geometry's start gap and press depths). A run with another
preset or press depth is refused with a one-line error that says how to record a fitting
reference, instead of learning to track forces its switch does not have (the datasheet e-stop's
44 N against the paper reference's 8 N: the head is never latched).

The rest of the scenario may differ: the control period (references are tables in time, sampled
at the run's period), the plant step, contact and mesh settings, servo gains and sensor model
(they change a demonstration by little: re-record after large changes), the device among
interchangeable ones, the learner, the visualisation, and the hardware switch and connection
(an e-Series at 500 Hz needs a 2 ms control period and plant step). A CSV without a recording
next to it (written by hand or elsewhere) is used as given, unchecked.
"""

from __future__ import annotations

from pathlib import Path

from pydrake.common.yaml import yaml_load_typed

from station.scenario import Scenario, dump_scenario
from station.tasks import TaskError

#: The scenario fields a demonstration depends on (dotted paths).
REFERENCE_FIELDS = ("task", "switch_preset", "geometry")


def recording_path(reference_csv: Path) -> Path:
    """Where the scenario of a reference CSV is kept: `<name>.scenario.yaml` beside it."""
    return reference_csv.with_name(reference_csv.stem + ".scenario.yaml")


def write_recording(reference_csv: Path, scenario: Scenario, command: str) -> Path:
    """Write the resolved scenario a reference was recorded with, headed by the command."""
    path = recording_path(reference_csv)
    header = f"# The scenario {reference_csv.name} was recorded with:\n#   {command}\n"
    path.write_text(header + dump_scenario(scenario))
    return path


def _field(scenario: Scenario, dotted: str) -> object:
    value: object = scenario
    for name in dotted.split("."):
        value = getattr(value, name)
    return value


def check_reference(reference_csv: Path, scenario: Scenario, scenario_source: str) -> None:
    """TaskError naming the first field the run's scenario and the reference's recording differ
    in; nothing if they agree or if the CSV has no recording beside it."""
    path = recording_path(reference_csv)
    if not path.is_file():
        return
    try:
        recorded = yaml_load_typed(schema=Scenario, filename=str(path))
    except (RuntimeError, ValueError) as error:
        raise TaskError(f"{path}: not a scenario ({str(error).splitlines()[0]})") from None
    for name in REFERENCE_FIELDS:
        was, now = _field(recorded, name), _field(scenario, name)
        if was != now:
            raise TaskError(
                f"{reference_csv}: recorded with {name} {was!r}, this run has {now!r}; record a"
                f" reference for this scenario (python -m apps.record_reference --scenario"
                f" {scenario_source} [--override YAML] --out FILE) and pass it: run_task"
                f" --reference FILE, reproduce --references DIR (<task>_reference.csv)"
            )
