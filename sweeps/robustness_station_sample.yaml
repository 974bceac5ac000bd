# A seeded sample of 48 of the station study's 336 runs (sweeps/robustness_station.yaml): a first
# look in about 20 minutes on two cores. Run it into the same DIR as the full study, and the full
# one later skips these 48 (the cells are the same, by digest).
# Run: python -m apps.sweep --spec sweeps/robustness_station_sample.yaml --out runs/sweep_station
fidelity: station
iterations: 30
control_periods_s: [0.008]
methods: [admittance, admittance_tuned, cfdl_mfac, sg_ilc_prior]
family: station
seeds: [0, 1, 2]
sample: {count: 48, seed: 0}
