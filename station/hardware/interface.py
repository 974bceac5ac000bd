"""The hardware interface: a real (or emulated) UR5 over ur_rtde and a wrist F/T sensor, behind
the simulated station's port contract (ARCHITECTURE.md).

`MakeHardwareInterface(config)` returns a `HardwareInterface` Diagram with exactly the station's
ports:

    input   ur5.position (6, rad)            servoJ joint position command
    outputs ur5.position_measured (6, rad)   getActualQ (+ calibration offsets)
            ur5.velocity_estimated (6, rad/s) getActualQd
            ur5.state_estimated (12)         [q; q̇]
            ft.wrench (6, N, N·m)            environment's wrench on the tool, sensor frame, tool
                                             weight compensated; NaN while the sample is invalid
            station.status (8)               fault flags, layout of systems/safety_supervisor.py

Inside, the command goes through a `SafetySupervisor` (the interface never drives the arm without
the second safety layer) to `UrRtdeDriver` (driver.py), whose periodic update is the whole I/O
cycle. The rooms of the hardware path: rtde_link.py (opening ur_rtde), connection.py (the open
connection, its threads and the stop sequence), pacing.py, rtde_status.py (reading and fault
flags), wrench.py (F/T compensation and tare), homing.py (moves between episodes), tick_log.py.

Meshcat (optional): a model-only UR5 plant posed from the measured joints.
"""

import dataclasses
from collections.abc import Callable

import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizer, SceneGraph
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from station.geometry import add_arm_and_tool
from station.hardware import ft_drivers as ft
from station.hardware.config import HardwareConfig, validate_hardware_config
from station.hardware.driver import UrRtdeDriver
from station.hardware.homing import MoveConfig, MoveResult
from station.hardware.rtde_link import (
    DASHBOARD_PORT,
    RTDE_PORT,
    Connector,
    connect_ur_rtde,
    make_ft_for,
    probe_reachable,
)
from systems import safety_supervisor as ss

# --------------------------------------------------------------------------------------------
# The Diagram
# --------------------------------------------------------------------------------------------

EXPORTED_OUTPUTS = (
    "ur5.position_measured",
    "ur5.velocity_estimated",
    "ur5.state_estimated",
    "ft.wrench",
    "station.status",
)
SUPERVISED = ("ur5.position_measured", "ur5.velocity_estimated", "ft.wrench", "station.status")


class HardwareInterface(Diagram):
    """SafetySupervisor → UrRtdeDriver, exporting the simulated station's ports."""

    def __init__(
        self,
        config: HardwareConfig,
        connector: Connector = connect_ur_rtde,
        ft_factory: Callable[[HardwareConfig, object, object], ft.FtSource] = make_ft_for,
        meshcat: Meshcat | None = None,
    ) -> None:
        super().__init__()
        self.config = config
        self.visual_plant: MultibodyPlant | None = None
        builder = DiagramBuilder()
        safety = dataclasses.replace(config.safety, control_period_s=config.control_period_s)
        self.driver = builder.AddNamedSystem(
            "ur_rtde_driver", UrRtdeDriver(config, connector, ft_factory)
        )
        self.supervisor = builder.AddNamedSystem("safety_supervisor", ss.SafetySupervisor(safety))
        builder.ExportInput(self.supervisor.GetInputPort("ur5.position_command"), "ur5.position")
        builder.Connect(
            self.supervisor.GetOutputPort("ur5.position"), self.driver.GetInputPort("ur5.position")
        )
        builder.Connect(
            self.supervisor.GetOutputPort("tripped"), self.driver.GetInputPort("stop_request")
        )
        for name in SUPERVISED:
            builder.Connect(self.driver.GetOutputPort(name), self.supervisor.GetInputPort(name))
        for name in EXPORTED_OUTPUTS:
            builder.ExportOutput(self.driver.GetOutputPort(name), name)
        if meshcat is not None:
            self._add_visualization(builder, meshcat)
        builder.BuildInto(self)
        self.set_name("hardware_interface")

    def _add_visualization(self, builder: DiagramBuilder, meshcat: Meshcat) -> None:
        """Show the measured arm in Meshcat: a model-only plant (never simulated) of the arm and
        its tool posed from `ur5.position_measured` (the nominal model; joint offsets are already
        applied)."""
        scene_graph = builder.AddNamedSystem("visual_scene_graph", SceneGraph())
        plant = MultibodyPlant(0.0)
        plant.RegisterAsSourceForSceneGraph(scene_graph)
        add_arm_and_tool(plant, scene_graph)
        plant.Finalize()
        self.visual_plant = plant  # MultibodyPositionToGeometryPose keeps a reference
        to_pose = builder.AddNamedSystem("visual_pose", MultibodyPositionToGeometryPose(plant))
        builder.Connect(
            self.driver.GetOutputPort("ur5.position_measured"), to_pose.get_input_port()
        )
        builder.Connect(
            to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id())
        )
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)

    def fault_message(self, root: Context) -> str:
        """'' while fine; else one line (the supervisor's trip and the driver's stop reason), for
        a rig's `status_fault`. `root` is the context of this Diagram or of one containing it."""
        message = self.supervisor.fault_message(self.supervisor.GetMyContextFromRoot(root))
        reason = self.driver.stop_reason
        if not self.driver.stopped:
            text = message
        elif message and reason.startswith(message):
            text = f"{message}; hardware stopped"  # the rig halted the arm on this trip
        else:
            # The driver stopped on its own (a controller fault, a homing move): the cause comes
            # first; a trip that followed only lists the stopped arm's flags.
            text = "; ".join(part for part in (f"hardware stopped ({reason})", message) if part)
        return text + self._dry_run_hint(text)

    def _dry_run_hint(self, message: str) -> str:
        """Against the loopback emulator (not real time) a stale-data stop is most often the
        machine, not the code: say which settings a dry run takes."""
        config = self.config
        stale = (ss.FAULT_NAMES[ss.FT_STALE], ss.FAULT_NAMES[ss.TIMESTAMP_FROZEN])
        if not any(name in message for name in stale) or not ft.is_loopback(config.robot_ip):
            return ""
        hint = "; a dry run against the emulator? "
        if not config.emulator_lock_step:
            hint += "run it in lock step (apps.emulate_ur --lock-step with emulator_lock_step: "
            hint += "true) or "
        hint += "widen its staleness limits"
        if config.controller_rate_hz == 500.0 and config.rt_priority > 0:
            hint += " and set rt_priority: 0 (a real-time client starves an emulator beside it)"
        return hint + " (docs/dry_runs.md)"

    def move_to(self, q_model: np.ndarray, move: MoveConfig | None = None) -> MoveResult:
        """Between episodes: a slow servoJ move to `q_model` (UrRtdeDriver.move_to)."""
        return self.driver.move_to(q_model, move)

    def measured_positions(self) -> np.ndarray:
        """Between episodes: the arm's joints now (model joints, rad; NaN if not connected)."""
        return self.driver.measured_positions()

    def reconnect(self, root: Context) -> None:
        """Operator action after a fault: reconnect the robot and clear the supervisor's latch."""
        self.driver.reconnect(self.driver.GetMyMutableContextFromRoot(root))
        self.supervisor.reset(self.supervisor.GetMyMutableContextFromRoot(root))

    def close(self) -> None:
        """Stop sequence if still connected (servoStop → stopScript → disconnect)."""
        self.driver.stop("shutdown")
        self.driver.link.join_keeper()

    def __enter__(self) -> "HardwareInterface":
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def MakeHardwareInterface(  # noqa: N802 - Drake's naming of builders
    config: HardwareConfig,
    meshcat: Meshcat | None = None,
    connector: Connector = connect_ur_rtde,
    ft_factory: Callable[[HardwareConfig, object, object], ft.FtSource] = make_ft_for,
) -> HardwareInterface:
    """Validate, check the robot is reachable, and build the interface (connects on
    Simulator.Initialize()). With `meshcat` the measured arm is shown there. `connector` and
    `ft_factory` replace ur_rtde and the sensor (tests)."""
    validate_hardware_config(config)
    if connector is connect_ur_rtde:
        probe_reachable(config.robot_ip, (RTDE_PORT, DASHBOARD_PORT), config.connect_timeout_s)
    return HardwareInterface(config, connector, ft_factory, meshcat)
