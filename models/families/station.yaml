# The stations a result must hold on: each member a YAML override of the task's station scenario
# (station/scenario.py), as `--override` takes it. The shipped references are accepted for every
# member (they change neither the task, the geometry nor the switches; the datasheet switches
# need their own recorded references, apps.record_reference, and are not here), but at the
# task's speed the command-smoothing members exert another force along the same path: the
# `station_own_references` family runs those two on references recorded on them. A box placed
# off from where the model has it is not a station member: in the simulation every task pose
# follows the scenario's `switch_box`, so moving it moves the task with it; try that against the
# emulator, whose box can be placed apart from the controller's (apps.emulate_ur --override).
# Run them all: python -m apps.reproduce --fidelity station --family station --iterations 30 --out DIR
description: Servo gains, command smoothing, sensor noise and a real arm's start-pose scatter.
scenario_overrides:
  nominal: "{}"
  servo_gains_x0.5: "{servo: {kp: [4000.0, 4000.0, 2000.0, 400.0, 400.0, 400.0], kd: [200.0, 200.0, 100.0, 8.0, 8.0, 8.0]}}"
  servo_gains_x2: "{servo: {kp: [16000.0, 16000.0, 8000.0, 1600.0, 1600.0, 1600.0], kd: [800.0, 800.0, 400.0, 32.0, 32.0, 32.0]}}"
  smoothing_20ms: "{servo: {lookahead_time_constant_s: 0.02}}"
  smoothing_150ms: "{servo: {lookahead_time_constant_s: 0.15}}"
  sensor_noise_x2: "{ft_sensor: {force_noise_std_N: 0.1, torque_noise_std_Nm: 0.002}}"
  # A homing move does not return a real arm exactly: each trial starts N(0, 1e-4 rad) per joint
  # off the start pose (a UR5's repeatability), seeded.
  start_pose_scatter_1e-4: "{start_pose_scatter_rad: 0.0001}"
