"""Loopback UR controller emulator that ur_rtde 1.6.5 can drive (tests and dry runs only): a
program beside the apps (`python -m apps.emulate_ur`), which speaks the robot's protocol and
uses the station from outside (`plant_arm.PlantArm`, the simulated station as the arm).

Speaks RTDE (30004), the dashboard (29999) and the script port (30003) on 127.0.0.1, emulates the
register protocol of ur_rtde's control script, serves a simulated F/T sensor (UDP 49152: an
OptoForce Ethernet DAQ or an ATI Net F/T's RDT, as the client's ft_source says), and injects faults
on a schedule. The arm behind it is pluggable (`EmulatedArm`).
Run it in a separate process from ur_rtde: the client's constructors hold the GIL.
"""

from emulator.arm import (
    EmulatedArm,
    KinematicArm,
    KinematicArmConfig,
)
from emulator.controller import ControllerConfig, ControllerCore
from emulator.faults import FAULT_KINDS, FaultSpec, parse_fault
from emulator.servers import EmulatorConfig, UrEmulator

__all__ = [
    "FAULT_KINDS",
    "ControllerConfig",
    "ControllerCore",
    "EmulatedArm",
    "EmulatorConfig",
    "FaultSpec",
    "KinematicArm",
    "KinematicArmConfig",
    "UrEmulator",
    "parse_fault",
]
