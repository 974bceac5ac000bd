# Twist the two-position stay-put selector knob from position 0 to position 1 (90 degrees).
# Reduced-model task: the paper's Table I initial parameters, the demonstration reference and the
# environment profile (CSV files next to this file, written by `python -m apps.make_reduced_tasks`),
# and the error sources of each preset. The "paper" preset is the default.
name: twist_gear_knob
description: Twist the two-position stay-put selector knob from position 0 to position 1 (90 degrees).
axis: {kind: rotation, position_unit: rad, force_unit: N*m}
control_period_s: 0.008
duration_s: 3.0
initial_parameters: {m: 1.0, b: 0.945, k: 0.945}
reference_csv: twist_gear_knob_reference.csv
profile_csv: twist_gear_knob_profile.csv
default_preset: paper
presets:
  paper:
    lag_time_constant_s: 0.05
    force_noise_fraction_of_peak: 0.001
    noise_seed: 12
    initial_offset: -2.0e-3
    stiffness_mismatch: 0.002
    force_sign: reaction
  ideal:
    lag_time_constant_s: 0.0
    force_noise_fraction_of_peak: 0.0
    noise_seed: 12
    initial_offset: 0.0
    stiffness_mismatch: 0.0
    force_sign: reaction
  paper_sign:
    lag_time_constant_s: 0.05
    force_noise_fraction_of_peak: 0.001
    noise_seed: 12
    initial_offset: -2.0e-3
    stiffness_mismatch: 0.002
    force_sign: paper
# The paper's Table II (RMSE after 750 iterations, and MDR), for comparison only.
paper_table2:
  admittance: {position: 1.177933e-1, force: 1.074198e-1}
  cfdl_mfac: {position: 8.133682e-2, force: 8.047331e-2}
  cfdl_mfac_mdr: {position: 8.809201e-4, force: 7.423573e-4}
  ilc_mbk: {position: 3.359886e-4, force: 4.433461e-5}
  ilc_mbk_mdr: {position: 1.172015e-1, force: 1.067252e-1}
