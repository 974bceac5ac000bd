"""`make demo`: the main job on the embedded default, printed and written to runs/demo/.

Runs our SG-ILC against the paper's baselines on all four tasks of the reduced model for 30
iterations at the UR5's 125 Hz, then prints the Table II layout.
"""

from __future__ import annotations

import sys

from apps.cli import run_main
from apps.reproduce import main as reproduce

DEMO = [
    "--iterations",
    "30",
    "--control-period",
    "0.008",
    "--methods",
    "admittance",
    "cfdl_mfac",
    "ilc_mbk",
    "ff_ilc",
    "sg_ilc",
    "sg_ilc_params_only",
    "--out",
    "runs/demo",
]


if __name__ == "__main__":
    run_main("demo", lambda: reproduce(DEMO + sys.argv[1:]))
