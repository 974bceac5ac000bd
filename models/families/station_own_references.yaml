# The station family's command-smoothing members, each tracking the references recorded on it
# (models/tasks/station/README.md): what the learner reaches on a robot whose servo lags
# otherwise, once its reference fits it (with the shipped references, `station`'s members of
# the same names, the reference's force does not).
# Run them: python -m apps.reproduce --fidelity station --family station_own_references --iterations 30 --out DIR
description: Command smoothing 20 and 150 ms, each with its own demonstrations as references.
scenario_overrides:
  smoothing_20ms: "{servo: {lookahead_time_constant_s: 0.02}}"
  smoothing_150ms: "{servo: {lookahead_time_constant_s: 0.15}}"
scenario_references:
  smoothing_20ms: ../tasks/station/smoothing_20ms
  smoothing_150ms: ../tasks/station/smoothing_150ms
