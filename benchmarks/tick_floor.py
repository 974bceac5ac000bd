"""The framework's floor of a control tick (part of `make bench`): what one Simulator step of
Python LeafSystems costs on this machine when it runs as the hardware loop runs it, once per
control period after a sleep, whatever the systems compute.

    python -m benchmarks.tick_floor [--period 0.008] [--ticks 600]

Each shape is a chain of trivial LeafSystems (a periodic discrete update that evaluates its
input port and writes its state: the least a controller's tick does through the framework),
stepped one control period per `AdvanceTo` after sleeping the period less 1 ms, its CPU time
taken on the thread's clock around the step alone (p50 / p99 / max µs over the ticks after the
first 50):

- `cxx_only`: one of Drake's own C++ systems (a DiscreteTimeDelay fed by a constant): the
  Simulator's step without any Python callback;
- `python_1`: one Python system;
- `python_N_loggers_L`: N Python systems, L of their outputs logged (VectorLogSink), the
  number of per-tick Python systems and loggers the hardware rig has (driver, supervisor,
  task-axis measurement, joint path, admittance, learner; the reference is Drake's
  TrajectorySource; five loggers). Its systems run more than one callback a tick each (the
  driver two, the supervisor its evaluation and two outputs, the learner two outputs): the
  shape is a lower bound of the rig's;
- the same, `_back_to_back`: its steps without the sleep, the code and data warm in the CPU's
  caches (what a microbenchmark of the parts would see).

The hardware tick's own figures (benchmarks/hardware_bench) are read against these: a tick
cannot cost less than the floor of its shape, so a target under that floor needs fewer Python
systems in the loop, not faster code in them. Nothing is asserted; JSON is printed.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, DiagramBuilder, DiscreteValues, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, DiscreteTimeDelay, LogVectorOutput

#: The hardware rig's per-tick Python systems and loggers (station/hardware_rig.py).
RIG_SYSTEMS = 6
RIG_LOGGERS = 5
WARM_UP_TICKS = 50
#: How long before the next tick the loop wakes (s), as the stream pacing's polling starts.
WAKE_AHEAD_S = 0.001


class _Trivial(LeafSystem):
    """u (6) in, x (6) out: x ← u + 1 each period."""

    def __init__(self, period_s: float) -> None:
        super().__init__()
        self._u = self.DeclareVectorInputPort("u", 6)
        self._x = self.DeclareDiscreteState(6)
        self.DeclareStateOutputPort("x", self._x)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)

    def _update(self, context: Context, state: DiscreteValues) -> None:
        state.get_mutable_vector(self._x).SetFromVector(self._u.Eval(context) + 1.0)


def _python_chain(period_s: float, systems: int, loggers: int) -> Simulator:
    builder = DiagramBuilder()
    chain = [builder.AddSystem(_Trivial(period_s)) for _ in range(systems)]
    for before, after in zip([chain[-1], *chain[:-1]], chain, strict=True):
        builder.Connect(before.get_output_port(), after.get_input_port())
    for system in chain[:loggers]:
        LogVectorOutput(system.get_output_port(), builder, period_s)
    return Simulator(builder.Build())


def _cxx_only(period_s: float) -> Simulator:
    builder = DiagramBuilder()
    source = builder.AddSystem(ConstantVectorSource(np.zeros(6)))
    delay = builder.AddSystem(DiscreteTimeDelay(period_s, 1, 6))
    builder.Connect(source.get_output_port(), delay.get_input_port())
    return Simulator(builder.Build())


def step_cpu_us(
    simulator: Simulator, period_s: float, ticks: int, sleep: bool = True
) -> dict[str, float]:
    """CPU µs of each one-period step after a sleep (or none: back to back), p50 / p99 / max."""
    simulator.Initialize()
    cpu = np.empty(ticks)
    for k in range(ticks):
        if sleep:
            time.sleep(max(period_s - WAKE_AHEAD_S, 0.0))
        start = time.thread_time_ns()
        simulator.AdvanceTo((k + 1) * period_s)
        cpu[k] = (time.thread_time_ns() - start) / 1e3
    kept = cpu[WARM_UP_TICKS:]
    p50, p99 = np.percentile(kept, [50, 99])
    return {"p50": float(p50), "p99": float(p99), "max": float(kept.max())}


def tick_floor(period_s: float = 0.008, ticks: int = 600) -> dict:
    """The floor of each shape (module docstring)."""
    if ticks <= WARM_UP_TICKS:
        raise ValueError(f"ticks = {ticks}; accepted: more than {WARM_UP_TICKS}")
    rig = f"python_{RIG_SYSTEMS}_loggers_{RIG_LOGGERS}"
    shapes = {
        "cxx_only": _cxx_only(period_s),
        "python_1": _python_chain(period_s, 1, 0),
        rig: _python_chain(period_s, RIG_SYSTEMS, RIG_LOGGERS),
    }
    figures = {name: step_cpu_us(sim, period_s, ticks) for name, sim in shapes.items()}
    figures[f"{rig}_back_to_back"] = step_cpu_us(
        _python_chain(period_s, RIG_SYSTEMS, RIG_LOGGERS), period_s, ticks, sleep=False
    )
    return {"period_s": period_s, "ticks": ticks, "step_cpu_us": figures}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--period", type=float, default=0.008)
    parser.add_argument("--ticks", type=int, default=600)
    args = parser.parse_args()
    if args.period <= WAKE_AHEAD_S:
        parser.error(f"--period {args.period}: accepted: more than {WAKE_AHEAD_S} s")
    try:
        print(json.dumps(tick_floor(args.period, args.ticks), indent=2))
    except ValueError as error:
        parser.error(str(error))


if __name__ == "__main__":
    main()
