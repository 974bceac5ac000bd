"""The learning methods by name: what `--methods` accepts and how each learner is built."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from systems.admittance import MATRIX, MBK
from systems.learners.base import ScheduleLearner
from systems.learners.cfdl_mfac import CfdlMfac, CfdlMfacConfig
from systems.learners.feedforward_ilc import FeedForwardIlc, FeedForwardIlcConfig
from systems.learners.fixed import FixedParameters
from systems.learners.ilc_mbk import IlcMbk, ilc_mbk_preset
from systems.learners.safe_gain_ilc import SafeGainIlc, ServoPrior, SgIlcConfig

Factory = Callable[[np.ndarray, int, float, np.ndarray], ScheduleLearner]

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
        u0, n, dt, SgIlcConfig(feedforward=False), ref
    ),
    # The first trial designed from the servo prior and the reference (SgIlcConfig.prior).
    "sg_ilc_prior": lambda u0, n, dt, ref: SafeGainIlc(
        u0, n, dt, SgIlcConfig(prior=ServoPrior(), feedforward=True), ref
    ),
    "sg_ilc_prior_params_only": lambda u0, n, dt, ref: SafeGainIlc(
        u0, n, dt, SgIlcConfig(prior=ServoPrior(), feedforward=False), ref
    ),
}

#: Human-readable labels for tables and figures.
LABELS = {
    "admittance": "Admittance (Table I)",
    "cfdl_mfac": "CFDL-MFAC",
    "ilc_mbk": "ILC-MBK (safeguarded)",
    "ilc_mbk_paper": "ILC-MBK (paper, literal)",
    "ilc_mbk_unstructured": "ILC-MBK (unstructured U)",
    "ff_ilc": "Feed-forward ILC",
    "sg_ilc": "SG-ILC (ours)",
    "sg_ilc_params_only": "SG-ILC, parameters only (ours)",
    "sg_ilc_prior": "SG-ILC, prior first trial (ours)",
    "sg_ilc_prior_params_only": "SG-ILC, prior first trial, parameters only (ours)",
}


def make_learner(
    method: str, u0: np.ndarray, n_steps: int, dt: float, reference: np.ndarray
) -> ScheduleLearner:
    """Build the named learner; raises KeyError naming the accepted methods."""
    if method not in METHODS:
        raise KeyError(f"unknown method {method!r}: accepted {', '.join(METHODS)}")
    return METHODS[method](u0, n_steps, dt, reference)


def parameterisation_of(method: str) -> str:
    """The admittance parameterisation a method's learner outputs."""
    return MATRIX if method == "ilc_mbk_unstructured" else MBK
