# Station scenario for the task twist_gear_knob: the station of bases/station.yaml with what is this
# task's own. Fields and accepted values: station/scenario.py (Scenario). Override any field from
# the command line with a YAML string, e.g. "{switch_preset: datasheet, ft_sensor: {noise_seed: 3}}".
base: station
task: twist_gear_knob
hardware_interface:
  # max_joint_speed: the joint command is bounded at 0.9x this (station_rig.py), so it sits
  # above what the twist asks (the tool 95 deg in 1.5 s, its joints up to 1.7 rad/s) with room
  # for a stiffer admittance, and within the UR5's joint limit (pi rad/s).
  safety: {max_joint_speed: 3.0}
