# Twist the latched emergency button to its reset angle to release it, and back.
# Reduced-model task: the paper's Table I initial parameters, the demonstration reference and the
# environment profile (CSV files next to this file, written by `python -m apps.make_reduced_tasks`),
# and the error sources of each preset. The "paper" preset is the default.
name: reset_estop
description: Twist the latched emergency button to its reset angle to release it, and back.
axis: {kind: rotation, position_unit: rad, force_unit: N*m}
control_period_s: 0.008
duration_s: 2.5
initial_parameters: {m: 0.06, b: 0.084, k: 0.084}
reference_csv: reset_estop_reference.csv
profile_csv: reset_estop_profile.csv
default_preset: paper
presets:
  paper:
    lag_time_constant_s: 0.05
    force_noise_fraction_of_peak: 0.001
    noise_seed: 14
    initial_offset: -2.0e-3
    stiffness_mismatch: 0.002
    force_sign: reaction
  ideal:
    lag_time_constant_s: 0.0
    force_noise_fraction_of_peak: 0.0
    noise_seed: 14
    initial_offset: 0.0
    stiffness_mismatch: 0.0
    force_sign: reaction
  paper_sign:
    lag_time_constant_s: 0.05
    force_noise_fraction_of_peak: 0.001
    noise_seed: 14
    initial_offset: -2.0e-3
    stiffness_mismatch: 0.002
    force_sign: paper
# The paper's Table II (RMSE after 750 iterations, and MDR), for comparison only.
paper_table2:
  admittance: {position: 3.315011e-2, force: 2.970556e-3}
  cfdl_mfac: {position: 1.066907e-2, force: 1.480440e-3}
  cfdl_mfac_mdr: {position: 6.054934e-4, force: 4.204934e-5}
  ilc_mbk: {position: 3.613088e-5, force: 3.609412e-5}
  ilc_mbk_mdr: {position: 3.309176e-2, force: 2.934093e-3}
