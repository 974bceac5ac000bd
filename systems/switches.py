"""SwitchBoxMechanics: the switch box's force laws (switch_laws.py) applied in a MultibodyPlant.

It reads the state of the switch box's model instance and outputs the generalized forces of the
switch joints, to be fed into the MultibodyPlant's `applied_generalized_force` input
(`add_switch_box_mechanics` does the wiring); the e-stop's latch is its discrete state.
"""

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Joint, ModelInstanceIndex
from pydrake.systems.framework import (
    BasicVector,
    Context,
    DiagramBuilder,
    DiscreteValues,
    LeafSystem,
)

from systems.switch_laws import (
    ESTOP_PUSH_JOINT,
    ESTOP_TWIST_JOINT,
    LATCHED,
    SWITCH_JOINTS,
    SWITCH_STATE_NAMES,
    UNLATCHED,
    ButtonParams,
    EStopParams,
    KnobParams,
    SwitchBoxConfig,
    SwitchLaws,
    require,
)

# --------------------------------------------------------------------------------------------
# The LeafSystem
# --------------------------------------------------------------------------------------------


class SwitchBoxMechanics(LeafSystem):
    """Springs, detents and the e-stop latch of one switch box in a MultibodyPlant.

    Input port:
      `switch_box_state`: the state [q; v] of the switch box's model instance, i.e.
          `plant.get_state_output_port(switch_box_instance)` (m, rad, m/s, rad/s).
    Output ports:
      `generalized_force` (plant.num_velocities()): the switch joints' generalized forces
          (N on the press joints, N·m on the knob and twist joints), zero at every other joint;
          connect to `plant.get_applied_generalized_force_input_port()` (or sum it there with an
          Adder if something else applies generalized forces too).
      `switch_state` (5): SWITCH_STATE_NAMES = [button_1.pressed, button_2.pressed,
          knob.position_index, estop.latched, estop.latch_state] (0/1 flags, index 0/1, latch
          state UNLATCHED/LATCHED/RELEASED = 0/1/2).
      `button_1.pressed`, `button_2.pressed`, `knob.position_index`, `estop.latched` (1 each):
          the same values as named ports.
      `switch_positions` (5): [button_1 depth m, button_2 depth m, knob angle rad,
          estop depth m, estop twist rad].
    State: one discrete value, the e-stop latch state, updated every `latch_update_period_s`.

    No output depends on time or on anything but the input and the latch state, and the
    plant's state output has no direct feedthrough, so plant -> mechanics -> plant is not an
    algebraic loop (the ports declare exactly these prerequisites).
    """

    def __init__(
        self,
        plant: MultibodyPlant,
        switch_box_instance: ModelInstanceIndex,
        config: SwitchBoxConfig | None = None,
    ) -> None:
        super().__init__()
        config = config if config is not None else SwitchBoxConfig()
        config.validate()
        self._config = config
        self._button = config.button
        self._knob = config.resolved_knob()
        self._estop = config.resolved_estop()
        self._nv_full = plant.num_velocities()
        self._instance = switch_box_instance

        joints = [plant.GetJointByName(name, switch_box_instance) for name in SWITCH_JOINTS]
        self._check_limits(joints)
        self._check_damping(joints[SWITCH_JOINTS.index(ESTOP_PUSH_JOINT)])
        # Where each switch joint's q and v sit in the instance's state vector [q_i; v_i]: map
        # the joints' plant-wide indices through the plant's own instance selection.
        nq_i = plant.num_positions(switch_box_instance)
        q_order = plant.GetPositionsFromArray(
            switch_box_instance, np.arange(plant.num_positions(), dtype=float)
        ).astype(int)
        v_order = plant.GetVelocitiesFromArray(
            switch_box_instance, np.arange(plant.num_velocities(), dtype=float)
        ).astype(int)
        self._iq = np.array([list(q_order).index(j.position_start()) for j in joints])
        self._iv = np.array([nq_i + list(v_order).index(j.velocity_start()) for j in joints])
        self._v_full = np.array([j.velocity_start() for j in joints])
        # Per-step fast path: plain-int rows and float laws, and a scratch force vector whose
        # other entries stay zero (SetFromVector copies it out).
        self._laws = SwitchLaws(self._button, self._knob, self._estop)
        self._rows_q = [int(i) for i in self._iq]
        self._rows_v_full = [int(i) for i in self._v_full]
        self._tau = np.zeros(self._nv_full)

        self._state_in = self.DeclareVectorInputPort(
            "switch_box_state", nq_i + plant.num_velocities(switch_box_instance)
        )
        self._latch_index = self.DeclareDiscreteState(
            np.array([float(LATCHED if config.estop_initially_latched else UNLATCHED)])
        )
        self.DeclarePeriodicDiscreteUpdateEvent(
            config.latch_update_period_s, 0.0, self._update_latch
        )
        prerequisites = {self._state_in.ticket(), self.xd_ticket()}
        self.DeclareVectorOutputPort(
            "generalized_force",
            self._nv_full,
            self._calc_generalized_force,
            prerequisites_of_calc=prerequisites,
        )
        self.DeclareVectorOutputPort(
            "switch_state",
            len(SWITCH_STATE_NAMES),
            self._calc_switch_state,
            prerequisites_of_calc=prerequisites,
        )
        for i, name in enumerate(SWITCH_STATE_NAMES[:4]):
            self.DeclareVectorOutputPort(
                name,
                1,
                lambda context, output, i=i: output.SetAtIndex(0, self._switch_state(context)[i]),
                prerequisites_of_calc=prerequisites,
            )
        self.DeclareVectorOutputPort(
            "switch_positions",
            len(SWITCH_JOINTS),
            lambda context, output: output.SetFromVector(self._positions(context)[0]),
            prerequisites_of_calc={self._state_in.ticket()},
        )

    # -- configuration ---------------------------------------------------------------------

    @property
    def button_params(self) -> ButtonParams:
        return self._button

    @property
    def knob_params(self) -> KnobParams:
        return self._knob

    @property
    def estop_params(self) -> EStopParams:
        return self._estop

    def state_rows(self, joint_name: str) -> tuple[int, int]:
        """Rows of a switch joint's position and velocity in the `switch_box_state` vector."""
        i = SWITCH_JOINTS.index(joint_name)
        return int(self._iq[i]), int(self._iv[i])

    def generalized_force_row(self, joint_name: str) -> int:
        """Row of a switch joint in the `generalized_force` output (its plant velocity index)."""
        return int(self._v_full[SWITCH_JOINTS.index(joint_name)])

    def _check_limits(self, joints: list[Joint]) -> None:
        """The SDF's hard stops must be the configured ones, or the two would fight."""
        expected = (
            self._button.travel_m,
            self._button.travel_m,
            self._knob.throw_rad,
            self._estop.stroke_m,
            self._estop.twist_max_rad,
        )
        for joint, upper in zip(joints, expected, strict=True):
            lo = float(joint.position_lower_limits()[0])
            hi = float(joint.position_upper_limits()[0])
            require(
                abs(lo) < 1e-9 and abs(hi - upper) < 1e-9,
                f"joint {joint.name()} has limits [{lo}, {hi}] but the switch configuration "
                f"expects [0, {upper}]",
            )

    def _check_damping(self, push: Joint) -> None:
        """A configured push damping must be the plant's (else the latched head can chatter)."""
        wanted = self._estop.push_damping_N_s_per_m
        if wanted is None:
            return
        have = float(push.default_damping_vector()[0])
        require(
            abs(have - wanted) < 1e-9,
            f"joint {push.name()} has damping {have} N·s/m but the switch configuration expects "
            f"{wanted}: call apply_switch_damping before the plant is finalized",
        )

    def set_estop_latched(
        self,
        context: Context,
        latched: bool,
        plant: MultibodyPlant | None = None,
        plant_context: Context | None = None,
    ) -> None:
        """Set the latch state; with the plant and its context, also put the head where it rests
        (the latched depth, or 0) with zero velocity and no twist."""
        context.SetDiscreteState(
            self._latch_index, np.array([float(LATCHED if latched else UNLATCHED)])
        )
        if plant is not None and plant_context is not None:
            push = plant.GetJointByName(ESTOP_PUSH_JOINT, self._instance)
            twist = plant.GetJointByName(ESTOP_TWIST_JOINT, self._instance)
            push.set_translation(plant_context, self._estop.latched_depth_m if latched else 0.0)
            push.set_translation_rate(plant_context, 0.0)
            twist.set_angle(plant_context, 0.0)
            twist.set_angular_rate(plant_context, 0.0)

    # -- calculations ----------------------------------------------------------------------

    def _positions(self, context: Context) -> tuple[np.ndarray, np.ndarray]:
        x = self._state_in.Eval(context)
        return x[self._iq], x[self._iv]

    def _switch_q(self, context: Context) -> list[float]:
        """The five switch positions as floats (one Eval, one tolist)."""
        x = self._state_in.Eval(context).tolist()
        return [x[i] for i in self._rows_q]

    def _latch_state(self, context: Context) -> int:
        # The latch is the only discrete state: the one-group accessor is the cheapest read.
        return int(round(context.get_discrete_state_vector().GetAtIndex(0)))

    def _update_latch(self, context: Context, discrete_state: DiscreteValues) -> None:
        x = self._state_in.Eval(context).tolist()
        latch = self._latch_state(context)
        nxt = self._laws.latch_next(latch, x[self._rows_q[3]], x[self._rows_q[4]])
        # discrete_state starts as a copy of the current state: only a change needs writing.
        if nxt != latch:
            discrete_state.get_mutable_vector(self._latch_index).SetAtIndex(0, float(nxt))

    def _switch_state(self, context: Context) -> np.ndarray:
        q = self._switch_q(context)
        latch = self._latch_state(context)
        pressed = self._laws.button_pressed_depth_m
        return np.array(
            [
                float(q[0] >= pressed),
                float(q[1] >= pressed),
                float(1 if q[2] >= self._laws.knob_half_throw_rad else 0),
                float(latch == LATCHED),
                float(latch),
            ]
        )

    def _calc_switch_state(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._switch_state(context))

    def _calc_generalized_force(self, context: Context, output: BasicVector) -> None:
        q = self._switch_q(context)
        latch = self._latch_state(context)
        laws, rows, tau = self._laws, self._rows_v_full, self._tau
        # The resistance pushes back towards rest, i.e. against the joint's positive direction.
        tau[rows[0]] = -laws.button(q[0])
        tau[rows[1]] = -laws.button(q[1])
        tau[rows[2]] = -laws.knob(q[2])
        tau[rows[3]] = -laws.estop_push(q[3], latch)
        tau[rows[4]] = -laws.estop_twist(q[4])
        output.SetFromVector(tau)


def apply_switch_damping(
    plant: MultibodyPlant, switch_box_instance: ModelInstanceIndex, config: SwitchBoxConfig
) -> None:
    """Give the switch joints the damping the configuration asks for, where it differs from the
    model file's (the datasheet e-stop's push joint); call before `plant.Finalize()`."""
    damping = config.resolved_estop().push_damping_N_s_per_m
    if damping is not None:
        joint = plant.GetMutableJointByName(ESTOP_PUSH_JOINT, switch_box_instance)
        joint.set_default_damping(damping)  # type: ignore[attr-defined]


def add_switch_box_mechanics(
    builder: DiagramBuilder,
    plant: MultibodyPlant,
    switch_box_instance: ModelInstanceIndex,
    config: SwitchBoxConfig | None = None,
    connect_applied_force: bool = True,
) -> SwitchBoxMechanics:
    """Add SwitchBoxMechanics for a finalized plant and wire its state input; by default also
    wire its force output straight into the plant's `applied_generalized_force` input (pass
    `connect_applied_force=False` to sum it with other generalized forces yourself)."""
    mechanics = builder.AddNamedSystem(
        "switch_box_mechanics", SwitchBoxMechanics(plant, switch_box_instance, config)
    )
    builder.Connect(
        plant.get_state_output_port(switch_box_instance),
        mechanics.GetInputPort("switch_box_state"),
    )
    if connect_applied_force:
        builder.Connect(
            mechanics.GetOutputPort("generalized_force"),
            plant.get_applied_generalized_force_input_port(),
        )
    return mechanics
