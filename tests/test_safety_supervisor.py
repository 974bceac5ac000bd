"""Tests of the SafetySupervisor: every trip condition trips within one control period, latches,
outputs the decelerating hold and is named by fault_message; nominal runs never trip; only
reset() clears; the pure checks against independent oracles; per-tick cost."""

import time

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, Context, DiagramBuilder, LeafSystem

from emulator.arm import UR5_HOME_Q
from systems import safety_supervisor as ss
from systems.ur5_kinematics import dh_tool_position, ur5_forward_kinematics

DT = 0.008
HOME = np.array(UR5_HOME_Q)


class Harness:
    """Drives a SafetySupervisor tick by tick: inputs for tick k, then one AdvanceTo."""

    def __init__(self, config: ss.SafetyConfig | None = None, status_size: int = ss.STATUS_SIZE):
        self.config = config or ss.SafetyConfig(control_period_s=DT)
        self.system = ss.SafetySupervisor(self.config, status_size)
        self.simulator = Simulator(self.system)
        self.context = self.simulator.get_mutable_context()
        self.k = 0
        self.command = HOME.copy()
        self.q = HOME.copy()
        self.qd = np.zeros(6)
        self.wrench = np.zeros(6)
        self.status = np.zeros(status_size)
        self._fix()
        self.simulator.Initialize()

    def _fix(self) -> None:
        for name, value in [
            ("ur5.position_command", self.command),
            ("ur5.position_measured", self.q),
            ("ur5.velocity_estimated", self.qd),
            ("ft.wrench", self.wrench),
            ("station.status", self.status),
        ]:
            self.system.GetInputPort(name).FixValue(self.context, value)

    def tick(self, **inputs: np.ndarray) -> np.ndarray:
        """Set the inputs seen at tick k, run the tick, return the output command of tick k."""
        for name, value in inputs.items():
            setattr(self, name, np.asarray(value, dtype=float))
        self._fix()
        out = self.position()
        self.tripped_at_tick = self.tripped()
        self.k += 1
        self.simulator.AdvanceTo(self.k * DT)
        return out

    def position(self) -> np.ndarray:
        return self.system.GetOutputPort("ur5.position").Eval(self.context).copy()

    def tripped(self) -> bool:
        return bool(self.system.GetOutputPort("tripped").Eval(self.context)[0])

    def faults(self) -> np.ndarray:
        return self.system.GetOutputPort("fault").Eval(self.context).copy()

    def message(self) -> str:
        return self.system.fault_message(self.context)


def ramp_ticks(h: Harness, n: int, speed: float = 0.3) -> None:
    """n safe ticks of a joint-0 ramp, the measured arm following one tick behind."""
    for _ in range(n):
        q_prev = h.command.copy()
        command = h.command.copy()
        command[0] += speed * DT
        h.tick(command=command, q=q_prev, qd=np.r_[speed, np.zeros(5)])


# ------------------------------------------------------------------ every trip condition

STATUS_CASES = [
    (ss.FT_STALE, "F/T stale"),
    (ss.FT_NONFINITE, "F/T non-finite"),
    (ss.LINK_LOST, "link lost"),
    (ss.TIMESTAMP_FROZEN, "RTDE data stale"),
    (ss.PROTECTIVE_STOP, "protective stop"),
    (ss.EMERGENCY_STOP, "emergency stop"),
    (ss.PROGRAM_NOT_RUNNING, "program not running"),
    (ss.FT_INVALID, "F/T invalid"),
]


def _condition_cases() -> list:
    cases = [
        pytest.param({"status": ss.status_vector(flag)}, flag, name, id=name.replace(" ", "_"))
        for flag, name in STATUS_CASES
    ]
    cases += [
        pytest.param(
            {"wrench": [0.0, 0.0, -95.0, 0, 0, 0]}, ss.FORCE_LIMIT, "force limit", id="force"
        ),
        pytest.param(
            {"wrench": [0, 0, 0, 0.0, 0.0, 2.5]}, ss.TORQUE_LIMIT, "torque limit", id="torque"
        ),
        pytest.param(
            {"wrench": [np.nan, 0, 0, 0, 0, 0]},
            ss.FT_NONFINITE,
            "F/T non-finite",
            id="nan_wrench_without_flag",
        ),
        pytest.param(
            {"command": HOME + [0.02, 0, 0, 0, 0, 0]},
            ss.JOINT_SPEED,
            "joint speed",
            id="command_speed",
        ),
        pytest.param(
            {"command": HOME + [np.inf, 0, 0, 0, 0, 0]},
            ss.NONFINITE_INPUT,
            "non-finite command",
            id="nonfinite_command",
        ),
        pytest.param(
            {"q": HOME + [0, 0.6, 0, 0, 0, 0]}, ss.WORKSPACE, "workspace", id="measured_out_of_box"
        ),
    ]
    return cases


@pytest.mark.parametrize(("condition", "code", "name"), _condition_cases())
def test_condition_trips_in_its_tick_latches_and_holds(condition: dict, code: int, name: str):
    h = Harness()
    ramp_ticks(h, 20, speed=0.3)
    assert not h.tripped() and h.message() == ""
    last_safe = h.command.copy()
    # The condition appears at tick k: the output of tick k is already the hold.
    safe_inputs = {"command": h.command, "q": h.q, "wrench": h.wrench, "status": h.status}
    out = h.tick(**condition)
    assert not np.allclose(out, h.command) or "command" not in condition
    assert h.tripped()
    assert h.faults()[code] == 1.0
    assert name in h.message()
    # The hold starts from the last safe command at its speed (0.3 rad/s) and decelerates.
    assert out[0] == pytest.approx(last_safe[0] + 0.3 * DT - 0.5 * 10.0 * DT * DT, abs=1e-9)
    # The condition goes away; the controller keeps commanding a ramp: the fault stays latched
    # and the output keeps decelerating to rest, never following the command again.
    restored = {k: np.asarray(v, dtype=float).copy() for k, v in safe_inputs.items()}
    outputs = [out]
    for _ in range(30):
        restored["command"] = restored["command"] + [0.3 * DT, 0, 0, 0, 0, 0]
        outputs.append(h.tick(**restored))
        assert h.tripped() and name in h.message()
    outputs = np.array(outputs)
    speeds = np.diff(np.r_[[last_safe], outputs], axis=0)[:, 0] / DT
    accel = np.diff(speeds) / DT
    assert np.all(accel <= 1e-9) and np.all(accel >= -10.0 - 1e-6)
    assert speeds[-1] == 0.0 and abs(outputs[-1, 0] - restored["command"][0]) > 0.05
    # Only the trip's cause is latched, not the consequences (speed of the diverging command).
    assert ss.fault_names(h.faults()) == [ss.FAULT_NAMES[code]]


def test_trip_is_visible_at_the_instant_the_input_changes() -> None:
    h = Harness()
    ramp_ticks(h, 5)
    # Between ticks: the outputs react at once (feedthrough); the next tick latches.
    appeared = h.k * DT + 0.3 * DT
    h.simulator.AdvanceTo(appeared)
    h.wrench = np.array([0.0, 0.0, 120.0, 0, 0, 0])
    h._fix()
    assert h.tripped() and "force limit (|F| = 120 N)" in h.message()
    h.simulator.AdvanceTo(appeared + DT)
    h.wrench = np.zeros(6)
    h._fix()
    assert h.tripped() and "force limit (|F| = 120 N)" in h.message()
    latched_at = float(h.message().split("t = ")[1].split(" s")[0])
    assert 0.0 < latched_at - appeared <= DT


def test_stale_cycles_allowed_counts_consecutive_ticks() -> None:
    h = Harness(ss.SafetyConfig(control_period_s=DT, stale_cycles_allowed=2))
    stale = ss.status_vector(ss.FT_STALE)
    for _ in range(5):  # intermittent stale ticks never trip
        h.tick(status=stale)
        h.tick(status=np.zeros(ss.STATUS_SIZE))
        assert not h.tripped_at_tick
    # The station reports the stale sample's wrench as NaN: explained by the flag, no trip yet.
    nan = np.full(6, np.nan)
    h.tick(status=stale, wrench=nan)
    h.tick(status=stale, wrench=nan)
    assert not h.tripped_at_tick
    h.tick(status=stale, wrench=nan)
    assert h.tripped_at_tick and h.message().endswith("F/T stale (3 stale tick(s))")


def test_nominal_motion_never_trips_and_passes_the_command() -> None:
    h = Harness()
    rng = np.random.default_rng(1)
    for k in range(250):  # 2 s of a slow multi-joint sine, a light contact wrench, sensor noise
        command = HOME + 0.05 * np.sin(2 * np.pi * 0.5 * k * DT) * np.ones(6)
        wrench = np.r_[0.0, 0.0, -8.0 * (k > 100), 0.0, 0.0, 0.05] + 0.1 * rng.standard_normal(6)
        out = h.tick(command=command, q=h.command, wrench=wrench)
        np.testing.assert_array_equal(out, command)
    assert not h.tripped() and h.message() == "" and not np.any(h.faults())


def test_reset_clears_only_when_called() -> None:
    h = Harness()
    ramp_ticks(h, 3)
    h.tick(status=ss.status_vector(ss.PROTECTIVE_STOP))
    h.tick(status=np.zeros(ss.STATUS_SIZE))
    h.simulator.Initialize()  # re-initialising the simulator (as the runner does) keeps it
    for _ in range(50):
        h.tick()
    assert h.tripped() and "protective stop" in h.message()
    h.system.reset(h.context)
    assert not h.tripped() and h.message() == ""
    out = h.tick(command=h.q)  # the arm is wherever the hold left it; command from there
    np.testing.assert_array_equal(out, h.q)
    ramp_ticks(h, 10)
    assert not h.tripped()
    # A condition still present after the reset trips again on the next tick.
    h.system.reset(h.context)
    h.tick(status=ss.status_vector(ss.LINK_LOST))
    assert h.tripped() and "link lost" in h.message()


def test_short_status_vector_of_the_sim_station() -> None:
    h = Harness(status_size=3)
    h.tick(status=[0.0, 0.0, 0.0])
    assert not h.tripped()
    h.tick(status=[0.0, 1.0, 0.0])
    assert h.tripped() and h.message().endswith("link lost")


def test_workspace_box_trips_at_the_first_tick_outside() -> None:
    center = ur5_forward_kinematics(HOME)[:3, 3]
    config = ss.SafetyConfig(
        control_period_s=DT, workspace_center=list(center), workspace_half_extents=[0.05] * 3
    )
    h = Harness(config)
    trip_tick = None
    for k in range(200):
        command = h.command + [0.8 * DT, 0, 0, 0, 0, 0]  # joint 0 at 0.8 rad/s (limit 1)
        outside = np.any(np.abs(ur5_forward_kinematics(command)[:3, 3] - center) > 0.05)
        h.tick(command=command, q=h.command)
        if outside:
            trip_tick = k
            break
        assert not h.tripped(), k
    assert trip_tick is not None and h.tripped() and "workspace" in h.message()


def test_workspace_centre_defaults_to_the_first_measured_pose() -> None:
    start = HOME + [0.3, 0.0, 0.0, 0.0, 0.0, 0.0]
    h = Harness()
    h.tick(command=start, q=start)  # first tick primes at the measured pose: no speed trip
    assert not h.tripped()
    h.tick(q=start + [0.0, 0.0, 0.5, 0.0, 0.0, 0.0])  # elbow 0.5 rad off: tool leaves the box
    assert "workspace" in h.message()


# ------------------------------------------------------------------ in a Diagram loop


class _ServoStation(LeafSystem):
    """A minimal station: state q follows the command one tick later (outputs from state)."""

    def __init__(self) -> None:
        super().__init__()
        self._cmd = self.DeclareVectorInputPort("ur5.position", 6)
        self._x = self.DeclareDiscreteState(HOME)
        self.DeclarePeriodicDiscreteUpdateEvent(DT, 0.0, self._update)
        self.DeclareStateOutputPort("ur5.position_measured", self._x)
        self.DeclareVectorOutputPort(
            "ur5.velocity_estimated",
            6,
            lambda c, o: o.SetFromVector(np.zeros(6)),
            prerequisites_of_calc={self.nothing_ticket()},
        )
        self.DeclareVectorOutputPort(
            "ft.wrench", 6, self._wrench, prerequisites_of_calc={self.xd_ticket()}
        )
        self.DeclareVectorOutputPort(
            "station.status",
            ss.STATUS_SIZE,
            lambda c, o: o.SetFromVector(np.zeros(8)),
            prerequisites_of_calc={self.nothing_ticket()},
        )

    def _update(self, context: Context, state) -> None:
        state.get_mutable_vector(0).SetFromVector(self._cmd.Eval(context))

    def _wrench(self, context: Context, output: BasicVector) -> None:
        # A wall: pushing joint 0 past HOME + 0.1 rad costs 2000 N/rad.
        q = context.get_discrete_state(0).get_value()
        output.SetFromVector(np.r_[0.0, 0.0, 2000.0 * max(q[0] - HOME[0] - 0.1, 0.0), 0, 0, 0])


class _Ramp(LeafSystem):
    def __init__(self) -> None:
        super().__init__()
        self.DeclareVectorOutputPort(
            "command", 6, lambda c, o: o.SetFromVector(HOME + [0.5 * c.get_time(), 0, 0, 0, 0, 0])
        )


def test_closed_loop_diagram_is_not_algebraic_and_stops_at_the_wall() -> None:
    builder = DiagramBuilder()
    station = builder.AddSystem(_ServoStation())
    ramp = builder.AddSystem(_Ramp())
    sup = builder.AddSystem(ss.SafetySupervisor(ss.SafetyConfig(control_period_s=DT)))
    builder.Connect(ramp.get_output_port(), sup.GetInputPort("ur5.position_command"))
    for name in ("ur5.position_measured", "ur5.velocity_estimated", "ft.wrench", "station.status"):
        builder.Connect(station.GetOutputPort(name), sup.GetInputPort(name))
    builder.Connect(sup.GetOutputPort("ur5.position"), station.GetInputPort("ur5.position"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(1.0)
    sup_context = sup.GetMyContextFromRoot(simulator.get_context())
    message = sup.fault_message(sup_context)
    assert "force limit" in message
    trip_t = float(message.split("t = ")[1].split(" s")[0])
    # Wall at +0.1 rad, 90 N = 0.045 rad in: reached at 0.29 s at 0.5 rad/s (+ one tick lag).
    assert 0.28 < trip_t < 0.31
    # The hold ramp from 0.5 rad/s at 10 rad/s² adds v²/2a = 12.5 mrad (+ a tick of lag).
    q = station.GetOutputPort("ur5.position_measured").Eval(
        station.GetMyContextFromRoot(simulator.get_context())
    )
    assert 0.145 < q[0] - HOME[0] < 0.145 + 0.0125 + 2 * 0.5 * DT  # not carried on to 0.5


# ------------------------------------------------------------------ pure parts


def test_dh_tool_position_matches_the_emulator_kinematics() -> None:
    rng = np.random.default_rng(3)
    cfg = ss.SafetyConfig()
    for q in [np.zeros(6), HOME, *rng.uniform(-3, 3, (50, 6))]:
        expected = ur5_forward_kinematics(q)[:3, 3]
        got = dh_tool_position(q, cfg.dh_d, cfg.dh_a, cfg.dh_alpha)
        np.testing.assert_allclose(got, expected, atol=1e-12)
    # PHYSICAL_DATA.md oracle: at q = 0 the wrist_3 origin is at (a2 + a3, -(d4 + d6), d1 - d5).
    np.testing.assert_allclose(
        dh_tool_position(np.zeros(6), cfg.dh_d, cfg.dh_a, cfg.dh_alpha),
        [-0.81725, -0.19145, -0.00549],
        atol=1e-5,
    )
    tool = dh_tool_position(np.zeros(6), cfg.dh_d, cfg.dh_a, cfg.dh_alpha, [0, 0, 0.1])
    np.testing.assert_allclose(tool, ur5_forward_kinematics(np.zeros(6), 0.1)[:3, 3], atol=1e-12)


def test_hold_step_and_box_violation() -> None:
    q, v = np.zeros(6), np.array([1.0, -1.0, 0.0, 0.05, 0, 0])
    for _ in range(20):
        q2, v2 = ss.hold_step(q, v, 10.0, DT)
        assert np.all(np.abs(v2) <= np.abs(v)) and np.all(np.abs(v - v2) <= 10.0 * DT + 1e-12)
        q, v = q2, v2
    assert np.all(v == 0.0)
    assert q[0] == pytest.approx(1.0 / (2 * 10.0), abs=1e-3)  # v²/2a
    assert ss.box_violation(np.array([0.3, 0, 0]), np.zeros(3), np.full(3, 0.1)) == (
        pytest.approx(0.2)
    )
    assert ss.box_violation(np.zeros(3), np.zeros(3), np.full(3, 0.1)) == 0.0


@pytest.mark.parametrize(
    ("field", "value", "words"),
    [
        ("max_force", -1.0, "max_force"),
        ("max_joint_speed", float("nan"), "max_joint_speed"),
        ("workspace_half_extents", [0.1, 0.1], "workspace_half_extents"),
        ("workspace_center", [0.0, 0.0, float("inf")], "workspace_center"),
        ("stale_cycles_allowed", -2, "stale_cycles_allowed"),
        ("dh_a", [0.0] * 5, "dh_a"),
    ],
)
def test_bad_config_is_a_one_line_error(field: str, value: object, words: str) -> None:
    config = ss.SafetyConfig()
    setattr(config, field, value)
    with pytest.raises(ValueError) as err:
        ss.SafetySupervisor(config)
    assert words in str(err.value) and "accepted" in str(err.value)
    assert "\n" not in str(err.value)


def test_config_loads_from_yaml() -> None:
    from pydrake.common.yaml import yaml_load_typed

    cfg = yaml_load_typed(
        schema=ss.SafetyConfig, data="{max_force: 30.0, workspace_center: [0.1, 0.2, 0.3]}"
    )
    assert cfg.max_force == 30.0 and cfg.workspace_center == [0.1, 0.2, 0.3]
    assert yaml_load_typed(schema=ss.SafetyConfig, data="{}").workspace_center is None


def test_per_tick_cost() -> None:
    h = Harness()
    ramp_ticks(h, 50)
    times = []
    for _ in range(1000):
        start = time.perf_counter()
        ramp_ticks(h, 1, speed=0.0)
        times.append(time.perf_counter() - start)
    p50, p99 = np.percentile(times, [50, 99]) * 1e6
    print(
        f"\nsupervisor tick (5 FixValue, output Eval, update): p50 {p50:.0f} us, p99 {p99:.0f} us"
    )
    assert p50 < 2000.0


# ------------------------------------------------------------------ fast path = array formulas


def _array_checks(cfg, inputs, previous, stale_counts, center):
    """The checks as numpy array formulas (the supervisor's former implementation): the oracle
    of the scalar per-tick path."""
    flags, values = np.zeros(ss.N_FAULTS), np.zeros(ss.N_FAULTS)
    status = np.asarray(inputs.status, dtype=float)
    for index in range(min(status.size, ss.STATUS_SIZE)):
        if not status[index] < 0.5:
            flags[index] = values[index] = 1.0
    ft_flagged = bool(flags[ss.FT_STALE] or flags[ss.FT_NONFINITE] or flags[ss.FT_INVALID])
    counts = np.array(stale_counts, dtype=float)
    for slot, index in enumerate(ss.STALE_FLAGS):
        counts[slot] = counts[slot] + 1.0 if flags[index] else 0.0
        values[index] = counts[slot]
        flags[index] = 1.0 if counts[slot] > cfg.stale_cycles_allowed else 0.0
    wrench = np.asarray(inputs.wrench, dtype=float)
    if not np.all(np.isfinite(wrench)):
        if not ft_flagged:
            flags[ss.FT_NONFINITE] = values[ss.FT_NONFINITE] = 1.0
    else:
        force, torque = np.linalg.norm(wrench[:3]), np.linalg.norm(wrench[3:])
        if force > cfg.max_force:
            flags[ss.FORCE_LIMIT], values[ss.FORCE_LIMIT] = 1.0, force
        if torque > cfg.max_torque:
            flags[ss.TORQUE_LIMIT], values[ss.TORQUE_LIMIT] = 1.0, torque
    command, q = np.asarray(inputs.command), np.asarray(inputs.q)
    if not all(np.all(np.isfinite(x)) for x in (command, q, np.asarray(inputs.qd))):
        flags[ss.NONFINITE_INPUT] = values[ss.NONFINITE_INPUT] = 1.0
        return flags, values, counts
    speed = float(np.max(np.abs(command - previous)) / cfg.control_period_s)
    if speed > cfg.max_joint_speed:
        flags[ss.JOINT_SPEED], values[ss.JOINT_SPEED] = 1.0, speed
    half = np.asarray(cfg.workspace_half_extents, dtype=float)
    dh = (cfg.dh_d, cfg.dh_a, cfg.dh_alpha)
    outside = max(
        ss.box_violation(ur5_tool(joints, dh, cfg.tool_offset), center, half)
        for joints in (command, q)
    )
    if outside > 0.0:
        flags[ss.WORKSPACE], values[ss.WORKSPACE] = 1.0, outside
    return flags, values, counts


def ur5_tool(q, dh, tool_offset) -> np.ndarray:
    """Standard DH chain with 4x4 matrices (independent of the scalar code)."""
    T = np.eye(4)
    for theta, d, a, alpha in zip(q, *dh, strict=True):
        ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
        T = T @ np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0, sa, ca, d],
                [0, 0, 0, 1],
            ]
        )
    return (T @ np.r_[tool_offset, 1.0])[:3]


def test_scalar_checks_match_the_array_formulas_on_random_inputs() -> None:
    """Flags and stale counts exactly, values to rounding (the FK is computed two ways), with
    NaN/inf in every input, short and NaN status vectors, every limit crossed now and then."""
    rng = np.random.default_rng(7)
    for _ in range(3000):
        cfg = ss.SafetyConfig(
            stale_cycles_allowed=int(rng.integers(0, 3)),
            max_force=float(rng.uniform(1.0, 100.0)),
            max_torque=float(rng.uniform(0.1, 3.0)),
            max_joint_speed=float(rng.uniform(0.1, 2.0)),
            tool_offset=list(rng.uniform(-0.1, 0.1, 3)) if rng.random() < 0.3 else [0.0] * 3,
        )

        def vec(n: int, scale: float, p_bad: float = 0.05) -> np.ndarray:
            v = rng.normal(0.0, scale, n)
            if rng.random() < p_bad:
                v[rng.integers(n)] = rng.choice([np.nan, np.inf, -np.inf])
            return v

        previous = HOME + vec(6, 0.05, 0.02)
        if rng.random() < 0.5:
            status = (rng.random(int(rng.integers(1, 9))) < 0.1).astype(float)
        else:
            status = np.where(rng.random(8) < 0.05, np.nan, 0.0)
        inputs = ss.CheckInputs(
            command=previous + vec(6, 0.01),
            q=HOME + vec(6, 0.05),
            qd=vec(6, 0.1),
            wrench=vec(6, 30.0),
            status=status,
        )
        counts = rng.integers(0, 3, 2).astype(float)
        center = ur5_tool(HOME, (cfg.dh_d, cfg.dh_a, cfg.dh_alpha), [0, 0, 0])
        center = center + rng.normal(0.0, 0.1, 3)
        want = _array_checks(cfg, inputs, previous, counts, center)
        got = ss.evaluate_checks(cfg, inputs, previous, counts, center)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[2], want[2])
        np.testing.assert_allclose(got[1], want[1], rtol=1e-12, atol=1e-15)
