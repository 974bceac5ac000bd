"""FixedParameters: pure admittance control, the task's initial (Table I) parameters throughout."""

from __future__ import annotations

from systems.learners.base import ScheduleLearner


class FixedParameters(ScheduleLearner):
    """The baseline: u(t) = u0 at every step, never updated (the base class's default law)."""

    method_name = "admittance"
