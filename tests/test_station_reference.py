"""The station's demonstrated references (station_rig.demonstration_reference)."""

from __future__ import annotations

import numpy as np
import pytest

from station.experiment import load_station_reference
from station.scenario import load_scenario
from station.station_rig import (
    DemonstrationError,
    check_operated,
    demonstration_reference,
    stroke_samples,
    task_stroke,
)


def test_demonstration_at_operating_speed_is_what_position_control_measures() -> None:
    scenario = load_scenario("press_auto_reset")
    table = demonstration_reference(scenario, repeats=2)
    stroke = stroke_samples(task_stroke(scenario), scenario.control_period_s)
    assert table.shape == (len(stroke), 4) and table[-1, 0] == pytest.approx(2.0)
    # The measured position lags the commanded stroke at speed, and bottoms out short of it.
    assert table[0, 2] == pytest.approx(-scenario.geometry.start_gap_m, abs=5e-5)
    assert 0.003 < table[:, 2].max() < stroke[:, 1].max()
    assert table[:, 3].min() < -3.0 and abs(table[0, 3]) < 0.2 and abs(table[-1, 3]) < 0.2
    np.testing.assert_allclose(np.gradient(table[:, 2], table[:, 0]), table[:, 1], atol=1e-9)


def test_a_demonstration_must_operate_its_switch() -> None:
    press = load_scenario("press_auto_reset", "{device: button_2}")
    check_operated(press, ["button_2 pressed", "knob 0->1", "button_2 released"])
    for events in (["button_2 pressed"], ["button_2 released", "button_2 pressed"],
                   ["button_1 pressed", "button_1 released"]):  # fmt: skip
        with pytest.raises(DemonstrationError, match="geometry.button_press_depth_m = 0.0045"):
            check_operated(press, events)
    check_operated(load_scenario("twist_gear_knob"), ["knob 0->1"])
    with pytest.raises(DemonstrationError, match="expected knob 0->1, got no switch event$"):
        check_operated(load_scenario("twist_gear_knob"), [])
    # The datasheet e-stop (0.16 N·m to reset) is not released at the paper's press depth.
    datasheet = load_scenario("reset_estop", "{switch_preset: datasheet}")
    with pytest.raises(DemonstrationError, match="expected estop released, got no switch event"):
        demonstration_reference(datasheet, repeats=1)


def test_demonstration_arguments_are_checked() -> None:
    scenario = load_scenario("press_auto_reset")
    with pytest.raises(ValueError, match="slowdown"):
        demonstration_reference(scenario, slowdown=0.5)
    with pytest.raises(ValueError, match="repeats"):
        demonstration_reference(scenario, repeats=0)
    with pytest.raises(ValueError, match="cutoff"):
        demonstration_reference(scenario, cutoff_hz=100.0)


@pytest.mark.parametrize(
    "task", ["press_auto_reset", "twist_gear_knob", "press_estop", "reset_estop"]
)
def test_shipped_references_are_operating_speed_demonstrations(task: str) -> None:
    # The shipped position is the measured one at speed, so it lags the commanded stroke.
    scenario = load_scenario(task)
    table = load_station_reference(task)
    stroke = stroke_samples(task_stroke(scenario), scenario.control_period_s)
    assert len(table) == len(stroke)
    lag = np.max(np.abs(table[:, 2] - stroke[:, 1])) / np.ptp(stroke[:, 1])
    assert 0.01 < lag < 0.3
