"""Where the real switch box is, from the arm touching it: the check before a first real trial.

Every pose of a task follows from the scenario's `switch_box` placement, and a trial starts
`geometry.start_gap_m` (2 mm) short of the modeled contact, so a box placed a few millimetres off
its model makes the first approach press the switch, or the trial miss it. The operator brings
the task's tool end onto its device by hand (freedrive or the pendant's jog: the push end on the
button's cap, the fork seated on the knob's bar, the cap end on the e-stop head), or a shim's
thickness (`standoff_m`) short of it; `placement_error` compares the tool end's pose measured
there (forward kinematics of the joint angles) with the model's pose of it at the device (task
coordinate x = 0, no press), and gives the `switch_box` translation that puts the model where
the device is. Only a translation: one touch cannot tell a turned or tilted panel from a turned
or tilted tool, so those are reported, not corrected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from station.geometry import make_controller_plant, task_frames, tip_target
from station.scenario import Scenario


@dataclass
class PlacementError:
    """The measured tool end against the model's, in the world (= UR5 base) frame.

    offset_W_m: measured tip position minus the model's (m).
    axial_m: its part along the task axis (+ = past the modeled contact, into the device).
    lateral_m: the length of its part across the axis.
    tilt_deg: angle between the measured tip axis and the model's task axis.
    turn_deg: the measured tip's turn about the axis against the model's (matters for the
        knob, whose fork must line up with the bar; not for a round push end or cap).
    switch_box_xyz_m: the box translation that puts the model's device at the measured one.
    """

    offset_W_m: np.ndarray
    axial_m: float
    lateral_m: float
    tilt_deg: float
    turn_deg: float
    switch_box_xyz_m: list[float]


def placement_error(
    scenario: Scenario, q_model: np.ndarray, standoff_m: float = 0.0
) -> PlacementError:
    """Compare the tool end at joint angles `q_model` (model joints) with the model's pose of it
    touching the scenario's device, or `standoff_m` short of it along the task axis."""
    plant, _, tool = make_controller_plant()
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, np.asarray(q_model, dtype=float))
    frames = task_frames(scenario)
    X_W_tip = plant.GetFrameByName(frames.tip_frame, tool).CalcPoseInWorld(context)
    X_W_model = tip_target(frames, 0.0, axial_m=0.0)
    axis_W = X_W_model.rotation().col(2)
    expected = X_W_model.translation() - standoff_m * axis_W
    offset = X_W_tip.translation() - expected
    axial = float(offset @ axis_W)
    R = (X_W_model.rotation().inverse() @ X_W_tip.rotation()).matrix()  # measured in model
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(R[2, 2])))))
    turn = math.degrees(math.atan2(float(R[1, 0]), float(R[0, 0])))
    box = np.asarray(scenario.switch_box.xyz_m, dtype=float) + offset
    return PlacementError(
        offset_W_m=offset,
        axial_m=axial,
        lateral_m=float(np.linalg.norm(offset - axial * axis_W)),
        tilt_deg=tilt,
        turn_deg=turn,
        switch_box_xyz_m=[round(float(v), 5) + 0.0 for v in box],  # no -0
    )
