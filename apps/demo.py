"""`make demo`: SG-ILC learning to press the auto-reset button on the simulated station.

Runs apps.run_task on station/scenarios/press_auto_reset.yaml with our SG-ILC for 5 iterations
(about 10 s), its first trial designed from the servo prior (`sg_ilc_prior`: the button is
pressed in every iteration; `sg_ilc` starts from Table I, as the paper does), writes runs/demo/
(summary.json, metrics.csv, figures, Meshcat replays), and prints the RMSE of every iteration
and the replay files to open in a browser. Extra arguments are passed on to run_task (e.g.
`--iterations 10`, `--meshcat`). The reduced-model Table II is `make reproduce`.
"""

from __future__ import annotations

import sys

from apps.cli import run_main
from apps.run_task import main as run_task

DEMO = [
    "--scenario",
    "station/scenarios/press_auto_reset.yaml",
    "--method",
    "sg_ilc_prior",
    "--iterations",
    "5",
    "--out",
    "runs/demo",
    "--overwrite",  # the demo's own directory: each `make demo` starts afresh
]


if __name__ == "__main__":
    run_main("demo", lambda: run_task(DEMO + sys.argv[1:]))
