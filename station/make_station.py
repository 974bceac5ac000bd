"""The station factory: the simulated station or the UR5 over ur_rtde, on `scenario.hardware`.

As the manipulation course's `MakeHardwareStation(scenario, meshcat, hardware=...)`: one switch,
and both branches export the port contract (`ur5.position` in; `ur5.position_measured`,
`ur5.velocity_estimated`, `ur5.state_estimated`, `ft.wrench`, `station.status` out; the
simulation adds the switch box's own state and the scene's outputs). The learning rigs build
on the same two builders (station/experiment.py `build_rig`).
"""

from __future__ import annotations

from pydrake.geometry import Meshcat
from pydrake.systems.framework import Diagram

from station.scenario import Scenario
from station.sim_station import build_sim_station


def MakeStation(  # noqa: N802 - Drake's naming of builders
    scenario: Scenario, meshcat: Meshcat | None = None, **hardware_hooks: object
) -> Diagram:
    """The simulated station's Diagram, or with `scenario.hardware` the hardware interface to
    the UR5 of `scenario.hardware_interface` (it connects on Simulator.Initialize()).
    `hardware_hooks`: MakeHardwareInterface's `connector` and `ft_factory` (tests)."""
    if not scenario.hardware:
        return build_sim_station(scenario, meshcat).diagram
    from station.hardware.interface import MakeHardwareInterface  # ur_rtde on this branch only

    return MakeHardwareInterface(scenario.hardware_interface, meshcat, **hardware_hooks)
