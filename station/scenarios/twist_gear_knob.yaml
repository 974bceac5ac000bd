# Station scenario for the task twist_gear_knob (fields: station/scenario.py, Scenario).
task: twist_gear_knob
control_period_s: 0.008
plant_time_step_s: 0.004
contact_model: hydroelastic_with_fallback
contact_approximation: sap
switch_preset: paper
ft_sensor:
  sample_period_s: 0.008
  force_noise_std_N: 0.05
  torque_noise_std_Nm: 0.001
  noise_seed: 0
  lowpass_cutoff_hz: 40.0
learner: admittance
visualization: {meshcat: false, contact_visualizer: true, publish_period_s: 0.032}
hardware: false
