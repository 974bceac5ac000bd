"""The learning methods by name: what `--methods` accepts and how each learner is built."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from systems.admittance import MATRIX, MBK
from systems.learners.base import ScheduleLearner
from systems.learners.cfdl_mfac import CfdlMfac, CfdlMfacConfig
from systems.learners.feedforward_ilc import FeedForwardIlc, FeedForwardIlcConfig
from systems.learners.fixed import FixedParameters
from systems.learners.gain_schedule import ServoPrior
from systems.learners.ilc_mbk import IlcMbk, ilc_mbk_preset
from systems.learners.safe_gain_ilc import HeldPrior, SafeGainIlc, SgIlcConfig

Factory = Callable[[np.ndarray, int, float, np.ndarray], ScheduleLearner]


@dataclass(frozen=True)
class TunedBaseline:
    """What a tuned baseline was tuned to on its robot (station/baselines.py holds them as data):
    the constant parameters u = [b/m, k/m, 1/m] of the tuned admittance, and for CFDL-MFAC its
    tuned settings, which learn from that constant (a practitioner's best fixed gains)."""

    u: np.ndarray
    cfdl: CfdlMfacConfig | None = None


TunedFactory = Callable[[TunedBaseline, int, float], ScheduleLearner]
#: The baselines tuned on the robot; their learners are built from a TunedBaseline, not from u0.
TUNED_METHODS: dict[str, TunedFactory] = {
    "admittance_tuned": lambda tuned, n, dt: FixedParameters(tuned.u, n, dt),
    "cfdl_mfac_tuned": lambda tuned, n, dt: CfdlMfac(tuned.u, n, dt, tuned.cfdl),
}

METHODS: dict[str, Factory] = {
    "admittance": lambda u0, n, dt, ref: FixedParameters(u0, n, dt),
    "cfdl_mfac": lambda u0, n, dt, ref: CfdlMfac(u0, n, dt, CfdlMfacConfig()),
    "ilc_mbk": lambda u0, n, dt, ref: IlcMbk(u0, n, dt, ref, ilc_mbk_preset("safeguarded")),
    "ilc_mbk_paper": lambda u0, n, dt, ref: IlcMbk(u0, n, dt, ref, ilc_mbk_preset("paper")),
    "ilc_mbk_unstructured": lambda u0, n, dt, ref: IlcMbk(
        u0, n, dt, ref, ilc_mbk_preset("unstructured")
    ),
    "ff_ilc": lambda u0, n, dt, ref: FeedForwardIlc(u0, n, dt, FeedForwardIlcConfig()),
    "sg_ilc": lambda u0, n, dt, ref: SafeGainIlc(u0, n, dt, SgIlcConfig(feedforward=True), ref),
    "sg_ilc_params_only": lambda u0, n, dt, ref: SafeGainIlc(
        u0, n, dt, SgIlcConfig(feedforward=False, tracking_headroom=0.0), ref
    ),
    # The first trial designed from the servo prior and the reference (SgIlcConfig.prior).
    "sg_ilc_prior": lambda u0, n, dt, ref: SafeGainIlc(
        u0, n, dt, SgIlcConfig(prior=ServoPrior(), feedforward=True), ref
    ),
    "sg_ilc_prior_params_only": lambda u0, n, dt, ref: SafeGainIlc(
        u0, n, dt, SgIlcConfig(prior=ServoPrior(), feedforward=False, tracking_headroom=0.0), ref
    ),
    # The prior's first trial repeated: the floor of the prior variants' worst trial / first.
    "sg_ilc_prior_held": lambda u0, n, dt, ref: HeldPrior(
        u0, n, dt, SgIlcConfig(prior=ServoPrior()), ref
    ),
}

#: Every method `--methods` accepts.
ALL_METHODS = [*METHODS, *TUNED_METHODS]

#: Human-readable labels for tables and figures.
LABELS = {
    "admittance": "Admittance (Table I)",
    "admittance_tuned": "Admittance, tuned on the robot",
    "cfdl_mfac": "CFDL-MFAC",
    "cfdl_mfac_tuned": "CFDL-MFAC, tuned on the robot",
    "ilc_mbk": "ILC-MBK (safeguarded)",
    "ilc_mbk_paper": "ILC-MBK (paper, literal)",
    "ilc_mbk_unstructured": "ILC-MBK (unstructured U)",
    "ff_ilc": "Feed-forward ILC",
    "sg_ilc": "SG-ILC (ours)",
    "sg_ilc_params_only": "SG-ILC, parameters only (ours)",
    "sg_ilc_prior": "SG-ILC, prior first trial (ours)",
    "sg_ilc_prior_params_only": "SG-ILC, prior first trial, parameters only (ours)",
    "sg_ilc_prior_held": "SG-ILC's prior first trial, held (not learned)",
}


def make_learner(
    method: str,
    u0: np.ndarray,
    n_steps: int,
    dt: float,
    reference: np.ndarray,
    tuned: TunedBaseline | None = None,
) -> ScheduleLearner:
    """Build the named learner (a tuned method from `tuned`, which it then needs); raises
    KeyError naming the accepted methods."""
    if method in TUNED_METHODS:
        if tuned is None or (method == "cfdl_mfac_tuned" and tuned.cfdl is None):
            raise ValueError(f"{method}: needs its tuned values (station/baselines.py)")
        return TUNED_METHODS[method](tuned, n_steps, dt)
    if method not in METHODS:
        raise KeyError(f"unknown method {method!r}: accepted {', '.join(ALL_METHODS)}")
    return METHODS[method](u0, n_steps, dt, reference)


def parameterisation_of(method: str) -> str:
    """The admittance parameterisation a method's learner outputs."""
    return MATRIX if method == "ilc_mbk_unstructured" else MBK
