# Press the emergency button through its stroke to the latch point and back.
# Reduced-model task: the paper's Table I initial parameters, the demonstration reference and the
# environment profile (CSV files next to this file, written by `python -m apps.make_reduced_tasks`),
# and the error sources of each preset. The "paper" preset is the default.
name: press_estop
description: Press the emergency button through its stroke to the latch point and back.
axis: {kind: translation, position_unit: m, force_unit: N}
control_period_s: 0.008
duration_s: 2.0
initial_parameters: {m: 20.0, b: 7.0, k: 2840.0}
reference_csv: press_estop_reference.csv
profile_csv: press_estop_profile.csv
default_preset: paper
presets:
  paper:
    lag_time_constant_s: 0.05
    force_noise_fraction_of_peak: 0.001
    noise_seed: 13
    initial_offset: -2.0e-5
    stiffness_mismatch: 0.002
    force_sign: reaction
  ideal:
    lag_time_constant_s: 0.0
    force_noise_fraction_of_peak: 0.0
    noise_seed: 13
    initial_offset: 0.0
    stiffness_mismatch: 0.0
    force_sign: reaction
  paper_sign:
    lag_time_constant_s: 0.05
    force_noise_fraction_of_peak: 0.001
    noise_seed: 13
    initial_offset: -2.0e-5
    stiffness_mismatch: 0.002
    force_sign: paper
# The paper's Table II (RMSE after 750 iterations, and MDR), for comparison only.
paper_table2:
  admittance: {position: 5.107179e-4, force: 9.348815e-1}
  cfdl_mfac: {position: 5.515682e-5, force: 1.349617e-1}
  cfdl_mfac_mdr: {position: 1.287761e-4, force: 2.180634e-1}
  ilc_mbk: {position: 1.161062e-5, force: 6.485387e-4}
  ilc_mbk_mdr: {position: 4.612571e-4, force: 7.932928e-1}
