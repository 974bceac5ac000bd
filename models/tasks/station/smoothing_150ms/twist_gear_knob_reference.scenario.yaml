# The scenario twist_gear_knob_reference.csv was recorded with:
#   python -m apps.record_reference --scenario station/scenarios/twist_gear_knob.yaml --override '{servo: {lookahead_time_constant_s: 0.15}}' --out models/tasks/station/smoothing_150ms/twist_gear_knob_reference.csv --overwrite
task: twist_gear_knob
device: ''
tool_end: ''
control_period_s: 0.008
plant_config:
  time_step: 0.004
  use_sampled_output_ports: false
  penetration_allowance: 0.001
  stiction_tolerance: 0.0001
  contact_model: hydroelastic_with_fallback
  discrete_contact_approximation: sap
  sap_near_rigid_threshold: 1.0
  contact_surface_representation: polygon
  adjacent_bodies_collision_filters: true
switch_mesh_resolution_hint_m: 0.02
tool_mesh_resolution_hint_m: 0.006
cap_pad_mesh_resolution_hint_m: 0.003
switch_preset: paper
switch_box:
  xyz_m: [-0.45, 0.0, 0.0]
  rpy_deg: [0.0, -90.0, 0.0]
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
  noise_table_samples: 8192
servo:
  kp: [8000.0, 8000.0, 4000.0, 800.0, 800.0, 800.0]
  kd: [400.0, 400.0, 200.0, 16.0, 16.0, 16.0]
  gravity_compensation: true
  lookahead_time_constant_s: 0.15
  velocity_lead_s: 0.0
  inverse_kinematics: path
learner: admittance
visualization:
  lcm_bus: default
  publish_period: 0.032
  publish_illustration: true
  default_illustration_color:
    rgba: [0.9, 0.9, 0.9, 1.0]
  publish_proximity: false
  default_proximity_color:
    rgba: [0.8, 0.0, 0.0, 1.0]
  initial_proximity_alpha: 0.5
  publish_contacts: true
  publish_inertia: false
  enable_meshcat_creation: false
  delete_on_initialization_event: true
  enable_alpha_sliders: false
hardware: false
hardware_interface:
  robot_ip: 127.0.0.1
  allow_non_loopback: false
  controller_rate_hz: 125.0
  servoj_lookahead_s: 0.1
  servoj_gain: 300.0
  watchdog_min_frequency_hz: 10.0
  rtde_flags:
    upload_script: true
    use_ext_ur_cap: false
    verbose: false
    upper_range_registers: false
    no_wait: false
    custom_script: false
    no_ext_ft: false
    disable_remote_control_check: false
  connect_timeout_s: 1.0
  rt_priority: 80
  ft_source:
    kind: optoforce_ethernet
    host: 127.0.0.1
    port: 49152
    allow_non_loopback: false
    counts_per_force: 10000.0
    counts_per_torque: 100000.0
    overload_mask: 1008
    error_mask: 64512
    stale_after_s: 0.02
  ft_first_sample_timeout_s: 0.5
  idle_keepalive_s: 60.0
  tool:
    mass: 0.0
    com: [0.0, 0.0, 0.0]
    sensor_rpy_in_tcp: [0.0, 0.0, 0.0]
  kinematics:
    joint_offsets: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
  safety:
    control_period_s: 0.008
    max_force: 90.0
    max_torque: 2.0
    max_joint_speed: 3.0
    stop_deceleration: 10.0
    workspace_half_extents: [0.15, 0.15, 0.15]
    tool_offset: [0.0, 0.0, 0.0]
    stale_cycles_allowed: 0
    dh_d: [0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823]
    dh_a: [0.0, -0.425, -0.39225, 0.0, 0.0, 0.0]
    dh_alpha: [1.5707963267948966, 0.0, 0.0, 1.5707963267948966, -1.5707963267948966,
      0.0]
  max_data_delay_s: 0.024
  pacing: rtde_stream
  emulator_lock_step: false
start_pose_scatter_rad: 0.0
base: ''
