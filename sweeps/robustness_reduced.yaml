# The robustness study of the reduced model: every method over the reduced family (servo lags,
# dead time, velocity forms, stiffness mismatch and variation, noise, a hard stop), three noise
# seeds, both control periods, 30 iterations: 3072 runs.
# Run: python -m apps.sweep --spec sweeps/robustness_reduced.yaml --out runs/sweep_reduced
fidelity: reduced
iterations: 30
control_periods_s: [0.008, 0.05]
methods: [admittance, admittance_tuned, cfdl_mfac, cfdl_mfac_tuned, sg_ilc, sg_ilc_params_only,
          sg_ilc_prior, sg_ilc_prior_params_only]
family: reduced
seeds: [0, 1, 2]
