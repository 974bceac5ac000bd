"""Hardware path: F/T sample sources and a loopback UR controller emulator.

`ft_drivers` holds the force/torque sensor parsers, UDP clients and the tool-weight compensation;
`ur_emulator` holds the loopback controller that ur_rtde 1.6.5 can talk to in tests.
Nothing here imports ur_rtde: the real client is only constructed in hardware mode.
"""
