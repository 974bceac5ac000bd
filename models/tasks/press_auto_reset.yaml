# Press an auto reset (momentary) push button past its contact point and let it return.
# Reduced-model task: the paper's Table I initial parameters, the demonstration reference and the
# environment profile (CSV files next to this file, written by `python -m apps.make_reduced_tasks`),
# and the error sources of each preset. The "paper" preset is the default.
name: press_auto_reset
description: Press an auto reset (momentary) push button past its contact point and let it return.
axis: {kind: translation, position_unit: m, force_unit: N}
control_period_s: 0.008
duration_s: 2.0
initial_parameters: {m: 12.0, b: 19.0, k: 2784.0}
reference_csv: press_auto_reset_reference.csv
profile_csv: press_auto_reset_profile.csv
default_preset: paper
presets:
  paper:
    lag_time_constant_s: 0.05
    force_noise_fraction_of_peak: 0.001
    noise_seed: 11
    initial_offset: -2.0e-5
    stiffness_mismatch: 0.002
    force_sign: reaction
  ideal:
    lag_time_constant_s: 0.0
    force_noise_fraction_of_peak: 0.0
    noise_seed: 11
    initial_offset: 0.0
    stiffness_mismatch: 0.0
    force_sign: reaction
  paper_sign:
    lag_time_constant_s: 0.05
    force_noise_fraction_of_peak: 0.001
    noise_seed: 11
    initial_offset: -2.0e-5
    stiffness_mismatch: 0.002
    force_sign: paper
# The paper's Table II (RMSE after 750 iterations, and MDR), for comparison only.
paper_table2:
  admittance: {position: 1.927901e-4, force: 3.056389e-1}
  cfdl_mfac: {position: 4.247734e-5, force: 9.556722e-2}
  cfdl_mfac_mdr: {position: 1.489895e-5, force: 2.589517e-2}
  ilc_mbk: {position: 1.428727e-5, force: 9.009233e-3}
  ilc_mbk_mdr: {position: 8.250754e-5, force: 7.929894e-2}
