# The station every task's scenario extends (`base: station` in station/scenarios/<task>.yaml):
# the arm, the switch box and its placement, the F/T sensor, the servo, and the robot's
# connection. Edit the robot's address, the box's placement and the calibration here, once for
# all four tasks; a task file holds what is its own. Fields and accepted values:
# station/scenario.py (Scenario); omitted fields keep their defaults.
device: ""              # "" = the task's usual device
tool_end: ""            # "" = the task's usual tool end
control_period_s: 0.008
plant_config:           # Drake's MultibodyPlantConfig
  time_step: 0.004
  contact_model: hydroelastic_with_fallback
  discrete_contact_approximation: sap
  use_sampled_output_ports: false
switch_mesh_resolution_hint_m: 0.02
tool_mesh_resolution_hint_m: 0.006
cap_pad_mesh_resolution_hint_m: 0.003
switch_preset: paper
switch_box: {xyz_m: [-0.45, 0.0, 0.0], rpy_deg: [0.0, -90.0, 0.0]}
geometry:
  start_gap_m: 0.002
  button_press_depth_m: 0.0045
  estop_press_depth_m: 0.0055
  knob_engage_clearance_m: 0.0005
  estop_reset_press_depth_m: 0.003
ft_sensor:
  sample_period_s: 0.008
  force_noise_std_N: 0.05
  torque_noise_std_Nm: 0.001
  noise_seed: 0
  force_bias_N: [0.0, 0.0, 0.0]
  torque_bias_Nm: [0.0, 0.0, 0.0]
  lowpass_cutoff_hz: 40.0
servo:
  kp: [8000.0, 8000.0, 4000.0, 800.0, 800.0, 800.0]
  kd: [400.0, 400.0, 200.0, 16.0, 16.0, 16.0]
  gravity_compensation: true
  lookahead_time_constant_s: 0.05
learner: admittance
visualization:          # Drake's VisualizationConfig (Meshcat only); enable_meshcat_creation: run_task starts a live Meshcat
  publish_period: 0.032
  publish_proximity: false
  publish_inertia: false
  publish_contacts: true
  enable_meshcat_creation: false
hardware: false         # true (or --hardware on the apps): run on the UR5 below instead of the simulation
hardware_interface:     # station/hardware/config.py (HardwareConfig); checked only when hardware is true
  # Loopback = the emulator: python -m apps.emulate_ur --scenario <a task's file> (a dry run).
  # A real arm: its address and allow_non_loopback: true (README, "Running on the real UR5").
  robot_ip: 127.0.0.1
  allow_non_loopback: false
  controller_rate_hz: 125.0   # CB3; 500 for an e-Series, with control_period_s: 0.002
  servoj_lookahead_s: 0.1
  servoj_gain: 300.0
  rt_priority: 80        # SCHED_FIFO while ticking (needs root or an rtprio limit; else a warning)
  pacing: rtde_stream    # each tick on the controller's next state package (wait_period: host clock)
  ft_source: !OptoForceEthernetConfig {host: 127.0.0.1, port: 49152}
  tool: {mass: 0.0, com: [0.0, 0.0, 0.0], sensor_rpy_in_tcp: [0.0, 0.0, 0.0]}
  kinematics: {joint_offsets: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]}
  # max_joint_speed: a press commands < 0.1 rad/s; the twists raise it in their own files.
  safety: {max_force: 90.0, max_torque: 2.0, max_joint_speed: 1.0,
           workspace_half_extents: [0.15, 0.15, 0.15]}
