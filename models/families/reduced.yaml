# The robots a reduced-model result must hold on: each member changes some error sources of a
# task's default preset (`paper`: 50 ms first-order lag, no dead time, the velocity lagging its
# own command, force noise 0.1 % of the peak, the initial offset, 0.2 % stiffness mismatch).
# Fields are those of `presets.<name>` in models/tasks/<task>.yaml (station/tasks.py ErrorSources).
# Run them all: python -m apps.reproduce --family reduced --iterations 30 --out DIR
description: Servo lags, dead time, velocity forms, stiffness mismatch and variation, noise, a hard stop.
members:
  nominal: {}
  lag_10ms: {lag_time_constant_s: 0.01}
  lag_20ms: {lag_time_constant_s: 0.02}
  lag_100ms: {lag_time_constant_s: 0.1}
  lag_250ms: {lag_time_constant_s: 0.25}
  dead_1_tick: {dead_time_ticks: 1}
  dead_2_ticks: {dead_time_ticks: 2}
  velocity_rate: {velocity_form: rate}
  mismatch_minus_20: {stiffness_mismatch: -0.2}
  mismatch_minus_5: {stiffness_mismatch: -0.05}
  mismatch_plus_5: {stiffness_mismatch: 0.05}
  mismatch_plus_20: {stiffness_mismatch: 0.2}
  stiffness_varying_10: {stiffness_variation: 0.1}
  noise_x3: {force_noise_fraction_of_peak: 0.003}
  noise_x10: {force_noise_fraction_of_peak: 0.01}
  hard_stop: {hard_stop_stiffness_factor: 1.0}
