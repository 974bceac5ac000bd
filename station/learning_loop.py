"""The learning controller every rig shares: reference + learner + admittance + the loggers.

The same LeafSystems connect, unchanged, to whichever plant a fidelity level provides (the reduced
model, the simulated station through its task-axis adapter, the real arm): the rig hands over the
system whose output port `measured` gives y = [v, x, f] and whose input port `command` takes
[x_c, v_c].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import DiagramBuilder, System
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from systems.admittance import AdmittanceConfig, AdmittanceController
from systems.learners.base import ScheduleLearner
from systems.learners.registry import TunedBaseline, make_learner, parameterisation_of
from systems.reference import ReferenceSource


@dataclass
class LearningLoop:
    """The controller side of a rig, and what every rig keeps of it (`rig_fields`)."""

    learner: ScheduleLearner
    admittance: AdmittanceController
    loggers: dict[str, VectorLogSink]
    reference: np.ndarray
    control_period_s: float

    def rig_fields(self) -> dict[str, object]:
        """The fields every rig shares (learner, admittance, loggers, reference, duration_s,
        control_period_s), for its constructor."""
        return {
            "learner": self.learner,
            "admittance": self.admittance,
            "loggers": self.loggers,
            "reference": self.reference,
            "duration_s": (len(self.reference) - 1) * self.control_period_s,
            "control_period_s": self.control_period_s,
        }


def add_learning_loop(
    builder: DiagramBuilder,
    method: str,
    u0: np.ndarray,
    reference: np.ndarray,
    control_period_s: float,
    plant_side: System,
    tuned: TunedBaseline | None = None,
) -> LearningLoop:
    """Add and wire the controller side to `plant_side` (its `measured` output and `command`
    input); `reference` is (n + 1, 3) r(t_i) at the period; `tuned`: a tuned baseline's values
    (registry.TUNED_METHODS).

    The loggers, named reference, measured and command, sample at the control period; the
    iteration runner turns them and the learner's schedule into an Episode.
    """
    dt = control_period_s
    n = len(reference) - 1
    measured, command = plant_side.GetOutputPort("measured"), plant_side.GetInputPort("command")
    source = builder.AddNamedSystem("reference", ReferenceSource(reference, dt))
    learner = builder.AddNamedSystem("learner", make_learner(method, u0, n, dt, reference, tuned))
    admittance = builder.AddNamedSystem(
        "admittance", AdmittanceController(AdmittanceConfig(dt, parameterisation_of(method)))
    )
    builder.Connect(source.get_output_port(), admittance.GetInputPort("reference"))
    builder.Connect(measured, admittance.GetInputPort("measured"))
    builder.Connect(learner.GetOutputPort("schedule"), admittance.GetInputPort("schedule"))
    builder.Connect(admittance.GetOutputPort("command"), command)
    ports = {
        "reference": source.get_output_port(),
        "measured": measured,
        "command": admittance.GetOutputPort("command"),
    }
    loggers = {}
    for name, port in ports.items():
        loggers[name] = LogVectorOutput(port, builder, dt)
        loggers[name].set_name(f"log_{name}")
    return LearningLoop(learner, admittance, loggers, reference, dt)
