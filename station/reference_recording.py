"""Which scenario a station reference was recorded with, and whether a run may use it.

A station reference (`apps.record_reference`) is a demonstration: the task's stroke played in
position control on the station of one scenario. It fits only runs that play the same stroke
against the same switch: so `record_reference` writes the resolved scenario next to the CSV
(`<name>.scenario.yaml`, `write_recording`), and before a run uses a reference `check_reference`
compares what decides the stroke and the switch's force law: the task, the task geometry (start
gap, press depths) and the parameters the switch preset gives the task's device (the push
buttons are the same in both presets, the knob and the e-stop are not). A run with another
press depth or a switch of other parameters is refused with a one-line error that says how to
record a fitting reference, instead of learning to track forces its switch does not have (the
datasheet e-stop's 44 N against the paper reference's 8 N: the head is never latched).

The rest of the scenario may differ: the control period (references are tables in time, sampled
at the run's period), the plant step, contact and mesh settings, servo gains and sensor model
(they change a demonstration by little: re-record after large changes), the device among
interchangeable ones, the learner, the visualisation, and the hardware switch and connection
(an e-Series at 500 Hz needs a 2 ms control period and plant step). A CSV without a recording
next to it (written by hand or elsewhere) is used as given, unchecked.
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

from station.scenario import Scenario, dump_scenario
from station.tasks import TaskError
from station.yaml_errors import YAML_ERRORS, load_typed, yaml_error_line
from systems.switch_laws import ButtonParams, EStopParams, KnobParams, SwitchBoxConfig

#: The scenario fields a demonstration depends on, besides its device's switch parameters.
REFERENCE_FIELDS = ("task", "geometry")


def recording_path(reference_csv: Path) -> Path:
    """Where the scenario of a reference CSV is kept: `<name>.scenario.yaml` beside it."""
    return reference_csv.with_name(reference_csv.stem + ".scenario.yaml")


def write_recording(reference_csv: Path, scenario: Scenario, command: str) -> Path:
    """Write the resolved scenario a reference was recorded with, headed by the command."""
    path = recording_path(reference_csv)
    header = f"# The scenario {reference_csv.name} was recorded with:\n#   {command}\n"
    path.write_text(header + dump_scenario(scenario))
    return path


def device_parameters(scenario: Scenario) -> ButtonParams | KnobParams | EStopParams:
    """The parameters the scenario's switch preset gives the device its task operates."""
    config = SwitchBoxConfig(preset=scenario.switch_preset)
    device = scenario.resolved_device
    if device.startswith("button"):
        return config.button
    return config.resolved_knob() if device == "knob" else config.resolved_estop()


def check_reference(reference_csv: Path, scenario: Scenario, scenario_source: str) -> None:
    """TaskError naming the first field the run's scenario and the reference's recording differ
    in; nothing if they agree or if the CSV has no recording beside it."""
    path = recording_path(reference_csv)
    if not path.is_file():
        return
    try:
        recorded = load_typed(Scenario, path.read_text())
    except YAML_ERRORS as error:
        raise TaskError(f"{path}: not a scenario ({yaml_error_line(error)})") from None
    differences = [
        f"{name} {getattr(recorded, name)!r}, this run has {getattr(scenario, name)!r}"
        for name in REFERENCE_FIELDS
        if getattr(recorded, name) != getattr(scenario, name)
    ]
    was, now = device_parameters(recorded), device_parameters(scenario)
    if type(was) is type(now):  # (another task's device is another kind of switch)
        differences += [
            f"switch_preset {recorded.switch_preset!r} ({scenario.resolved_device} {f.name}"
            f" {getattr(was, f.name)!r}), this run has {scenario.switch_preset!r}"
            f" ({getattr(now, f.name)!r})"
            for f in fields(was)
            if getattr(was, f.name) != getattr(now, f.name)
        ][:1]
    if differences:
        raise TaskError(
            f"{reference_csv}: recorded with {differences[0]}; record a reference for this"
            f" scenario (python -m apps.record_reference --scenario {scenario_source}"
            " [--override YAML] --out FILE) and pass it: run_task --reference FILE, reproduce"
            " --references DIR (<task>_reference.csv)"
        )
