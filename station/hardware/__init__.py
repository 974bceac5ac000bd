"""The hardware path: the UR5 over ur_rtde and a wrist F/T sensor behind the station's ports.

`interface.MakeHardwareInterface` builds it (interface.py lists the modules). The loopback
controller that ur_rtde can talk to in tests and dry runs is a program of its own, `emulator/`.
ur_rtde is imported in one place only (rtde_link.py), and only in hardware mode.
"""
