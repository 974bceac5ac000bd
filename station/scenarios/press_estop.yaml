# Station scenario for the task press_estop: the station of bases/station.yaml with what is this
# task's own. Fields and accepted values: station/scenario.py (Scenario). Override any field from
# the command line with a YAML string, e.g. "{switch_preset: datasheet, ft_sensor: {noise_seed: 3}}".
base: station
task: press_estop
