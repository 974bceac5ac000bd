"""The learning controller every rig shares: reference + learner + admittance + the loggers.

The same LeafSystems connect, unchanged, to whichever plant a fidelity level provides (the reduced
model, the simulated station through its task-axis adapter, the real arm): the rig hands over the
output port that measures y = [v, x, f] and the input port that takes the command [x_c, v_c].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import DiagramBuilder, InputPort, OutputPort
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from systems.admittance import AdmittanceConfig, AdmittanceController
from systems.learners.base import ScheduleLearner
from systems.learners.registry import TunedBaseline, make_learner, parameterisation_of
from systems.reference import ReferenceSource


@dataclass
class LearningLoop:
    learner: ScheduleLearner
    admittance: AdmittanceController
    loggers: dict[str, VectorLogSink]


def add_learning_loop(
    builder: DiagramBuilder,
    method: str,
    u0: np.ndarray,
    reference: np.ndarray,
    control_period_s: float,
    measured: OutputPort,
    command: InputPort,
    tuned: TunedBaseline | None = None,
) -> LearningLoop:
    """Add and wire the controller side; `reference` is (n + 1, 3) r(t_i) at the period;
    `tuned`: a tuned baseline's values (registry.TUNED_METHODS).

    The loggers, named reference, measured, command, parameters and feedforward, sample at the
    control period; the iteration runner turns them into an Episode.
    """
    dt = control_period_s
    n = len(reference) - 1
    source = builder.AddNamedSystem("reference", ReferenceSource(reference, dt))
    learner = builder.AddNamedSystem("learner", make_learner(method, u0, n, dt, reference, tuned))
    admittance = builder.AddNamedSystem(
        "admittance", AdmittanceController(AdmittanceConfig(dt, parameterisation_of(method)))
    )
    builder.Connect(source.get_output_port(), admittance.GetInputPort("reference"))
    builder.Connect(measured, admittance.GetInputPort("measured"))
    builder.Connect(learner.GetOutputPort("parameters"), admittance.GetInputPort("parameters"))
    builder.Connect(
        learner.GetOutputPort("feedforward_accel"), admittance.GetInputPort("feedforward_accel")
    )
    builder.Connect(admittance.GetOutputPort("command"), command)
    ports = {
        "reference": source.get_output_port(),
        "measured": measured,
        "command": admittance.GetOutputPort("command"),
        "parameters": learner.GetOutputPort("parameters"),
        "feedforward": learner.GetOutputPort("feedforward_accel"),
    }
    loggers = {}
    for name, port in ports.items():
        loggers[name] = LogVectorOutput(port, builder, dt)
        loggers[name].set_name(f"log_{name}")
    return LearningLoop(learner, admittance, loggers)
