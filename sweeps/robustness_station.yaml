# The robustness study on the full-physics station: four methods over the station family (servo
# gains, command smoothing, sensor noise, start-pose scatter), three sensor-noise seeds, 30
# iterations: 336 runs.
# Run: python -m apps.sweep --spec sweeps/robustness_station.yaml --out runs/sweep_station
fidelity: station
iterations: 30
control_periods_s: [0.008]
methods: [admittance, admittance_tuned, cfdl_mfac, sg_ilc_prior]
family: station
seeds: [0, 1, 2]
