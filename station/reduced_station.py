"""The reduced-fidelity station: reference + learner + admittance + ReducedContactPlant + loggers.

The cheapest rung of the fidelity ladder (ARCHITECTURE.md): the paper's own model along one task
axis, with the task's error sources. The same AdmittanceController and learner LeafSystems are
wired, unchanged, into the full station and the hardware interface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import VectorLogSink

from station.baselines import tuned_baseline
from station.iteration_runner import SimulatedRig
from station.learning_loop import add_learning_loop
from station.tasks import Task
from systems.admittance import AdmittanceController
from systems.learners.base import ScheduleLearner
from systems.learners.registry import TUNED_METHODS, TunedBaseline
from systems.reduced_plant import ReducedContactPlant


@dataclass
class ReducedRig(SimulatedRig):
    """A built reduced station and the handles the iteration runner needs."""

    diagram: Diagram
    learner: ScheduleLearner
    admittance: AdmittanceController
    plant: ReducedContactPlant
    loggers: dict[str, VectorLogSink]
    reference: np.ndarray
    duration_s: float
    control_period_s: float
    task: Task

    def start_episode(self, root: Context, iteration: int) -> None:
        """Same initial state every iteration (Assumption 1); the learner's state is untouched."""
        plant_context = self.plant.GetMyMutableContextFromRoot(root)
        self.plant.start_episode(plant_context, iteration, self.reference[0, :2])
        self.admittance.GetMyMutableContextFromRoot(root).SetDiscreteState(np.zeros(2))

    def status_fault(self, root: Context) -> str:
        """The reduced plant has no fault channel; faults are detected from the signals."""
        return ""


def build_reduced_station(
    task: Task, method: str, control_period_s: float, tuned: TunedBaseline | None = None
) -> ReducedRig:
    """Build the Diagram for one task and one learning method; a tuned baseline runs with
    `tuned`, by default with its values tuned on the task's robot (station/baselines.py)."""
    dt = control_period_s
    reference = task.reference(dt)
    n = task.n_steps(dt)
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", ReducedContactPlant(task.plant_config(dt), n + 1))
    tuned = tuned or (tuned_baseline(task, method, dt) if method in TUNED_METHODS else None)
    loop = add_learning_loop(builder, method, task.u0, reference, dt, plant, tuned)
    return ReducedRig(diagram=builder.Build(), plant=plant, task=task, **loop.rig_fields())
