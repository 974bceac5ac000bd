# Station scenario for the task press_estop. Fields and accepted values: station/scenario.py (Scenario);
# omitted fields keep their defaults. Override any field from the command line with a YAML string,
# e.g. "{switch_preset: datasheet, ft_sensor: {noise_seed: 3}}".
task: press_estop
device: ""              # "" = the task's usual device
tool_end: ""            # "" = the task's usual tool end
control_period_s: 0.008
plant_time_step_s: 0.004
contact_model: hydroelastic_with_fallback
contact_approximation: sap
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
visualization: {meshcat: false, contact_visualizer: true, publish_period_s: 0.032}
hardware: false
hardware_interface:     # placeholder: the hardware interface is later work
  robot_ip: 192.168.1.10
  ft_source: optoforce_eth
  ft_address: 192.168.1.11
  servoj_lookahead_s: 0.1
  servoj_gain: 300.0
