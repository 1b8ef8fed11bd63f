"""Traction subsystem model: traction and electric braking characteristics, blending with
the friction brake, speed and slip control -> motor torques (no FMI).

Demand ``u`` in -1..1 (the input ``command``, or in speed mode the PI controller's output):
u > 0 traction, u < 0 braking, u = 0 coasting. Speeds below are the speed estimate v.

**Traction** (u > 0): tractive effort at the wheel rims of the car (all four drives):

    F(v) = u F_0 (f_min + (1 - f_min) v / v_r)   0 <= v < v_r      (paper's ramp below 2 km/h)
    F(v) = u F_0                                 v_r <= v <= v_1   (constant effort)
    F(v) = u F_0 v_1 / v                         v_1 < v < v_max   (constant power)
    F(v) = 0                                     v >= v_max        (cut-off)

**Braking** (u < 0): total braking demand D = |u| B(v) with the electric braking
characteristic B(v) = B_0 for v <= v_b (constant effort), B_0 v_b / v above (constant
power); D stays B_0 |u| down to standstill. The electric brake fades out below the fade
speed v_f, linearly to zero at v_e: fade(v) = clip((v - v_e) / (v_f - v_e), 0, 1). The
friction brake demand is F_d = D (1 - fade(v)) (output ``traction.friction_brake_demand``
[N]), sent to the vehicle as the fraction d = min(F_d / F_fr,max, 1) of the full-service
brake pressure on every wheelset (outputs ``wheelsetK.brake_demand``, the vehicle's friction
brake inputs). The electric brake supplies E = D - F_est, where F_est = F_fr,max b is the
friction force the demand sent produces through the vehicle's brake cylinder as the
blending models it: the demand delayed by the dead time T_d,b, then a first-order lag
tau_b db/dt = d(t - T_d,b) - b (``blending.*``, exact update, the demand held over each
step as the vehicle holds it). While the cylinders fill, the electric brake covers what
they do not yet deliver, so E + friction stays D (T_d,b = tau_b = 0: F_est = F_d, E = D
fade(v), no compensation). E is limited to 0..D and, below v_e, to D v / v_e (the electric
brake's capacity vanishes at standstill).

(v < 0, rolling back, is taken as v = 0.) Speed estimate: v = mean(omega_r) R_0 / i with
the gear ratio i = z_g / z_p, low-pass filtered with time constant tau_v (exact first-order
update over each step, input held; tau_v = 0: unfiltered). Set point of each motor:

    T_set = k_j F R_0 / (4 i eta)      in traction (the motors supply the gear losses)
    T_set = -k_j E R_0 eta / (4 i)     in braking (the gear losses brake too)

(eta: gear efficiency; k_j: the slip controller's torque fraction of motor j, 1 without
slip). Optional first-order response tau_T dT/dt = T_set - T, integrated exactly over
each communication step with the set point held at its value at the start of the step;
tau_T = 0 gives T = T_set of the inputs at the start of the step.

**Speed mode** (``traction.mode`` = 1): u = clip(K_p e + I, -1, 1) with the speed error
e = v_set - v (input ``traction.speed_setpoint``), I' = K_i e, integrated by the forward
step I += K_i e dt unless u is saturated and e drives it further (conditional integration),
I kept within -1..1 (anti-windup). The integrator starts at I = command - K_p e (within
-1..1), so that u(0) is the ``command`` start value (bumpless) for a start near the set point.

**Slip control** (``slip_control.enabled``): per motor j, while |w_j| > w_th (input
``wheelsetJ.slip_velocity``, the wheelset's slip velocity R_0 omega_w - v from the vehicle)
k_j falls at the rate r_d down to k_min, otherwise it recovers at the rate r_u up to 1.

Per step [t_n, t_n+1] the inputs at t_n are held: the filter, controller, slip fractions and
friction estimate are updated over the step and the torques reported at t_n+1.

Implementation: the parameters, the inputs held and the state live in one float64 array,
``TractionModel.packed`` (slots :class:`kernels.TS`); the model's attributes read and write
it. The arithmetic is the compiled functions of kernels.py (numba, the operations in the
order of the equations above: the results are those of the same arithmetic in Python, bit
for bit); Python keeps the decay factors (``math.exp``, computed when the step size
changes), the brake cylinder's dead-time queue and the refusals. The FMU's step
(:meth:`TractionModel.step_values`, or :data:`step_compiled` directly) is one compiled call
on the common path: the last step size, ``command`` accepted, the modelled cylinder unused.
"""
from __future__ import annotations

import math
import struct
from collections import deque

import numpy as np

from ..common.errors import ModelInputError
from ..common.interface import BRAKE_DEMAND, COMMAND, MOTOR_TORQUE, ROTOR_SPEED, SLIP_VELOCITY
from ..common.interface import SPEED_SETPOINT as SPEED_SETPOINT_SIGNAL
from . import kernels as K
from .kernels import TS
from .parameters import MODE_SPEED, N_MOTORS, traction_parameters

#: The demand the traction FMU accepts on its input ``command``: -1 (full electric braking
#: along the braking characteristic) .. 1 (full AW0 traction characteristic).
COMMAND_BOUNDS = (-1.0, 1.0)
COMMAND_DESCRIPTION = ("Traction and braking demand: 0..1 a fraction of the AW0 traction characteristic, "
                       "-1..0 a fraction of the braking characteristic (electric brake blended with the "
                       "friction brake), 0 coasts; in speed mode (traction.mode = 1) only the start value "
                       "of the speed controller's demand; values outside -1..1 are refused")

#: The traction FMU's inputs beyond the drive interface (rotor speeds, command): the speed
#: set point and the wheelsets' slip velocities (fmus/common/interface.py)
SPEED_SETPOINT = (SPEED_SETPOINT_SIGNAL.name(), SPEED_SETPOINT_SIGNAL.unit, SPEED_SETPOINT_SIGNAL.describe())
SLIP_VELOCITY_PATTERN = SLIP_VELOCITY.pattern
SLIP_INPUTS = [(SLIP_VELOCITY.name(j), SLIP_VELOCITY.unit, SLIP_VELOCITY.describe(j)) for j in SLIP_VELOCITY.numbers]
#: the friction brake demand outputs, one per wheelset: the vehicle's brake inputs
#: (fmus/common/interface.py, BRAKE_DEMAND)
BRAKE_DEMAND_PATTERN = BRAKE_DEMAND.pattern

#: Outputs: (FMI name, unit, description): the motor torques of the interface, then the
#: monitoring outputs, then the friction brake demand and the controllers' states.
OUTPUTS = (
    [(MOTOR_TORQUE.name(i), MOTOR_TORQUE.unit, MOTOR_TORQUE.describe(i)) for i in MOTOR_TORQUE.numbers]
    + [("traction.tractive_effort", "N", "Tractive effort at the wheel rims of the car that the motor "
        "torques deliver through the gears: F = 4 T i eta / R_0 in traction, 4 T i / (eta R_0) in "
        "electric braking (negative) (monitoring)"),
       ("traction.speed_estimate", "m/s", "Speed estimated from the rotor speeds, mean(omega_r) R_0 / i, "
        "low-pass filtered: the speed the characteristics are evaluated at (monitoring)")]
    + [("traction.friction_brake_demand", "N", "Friction brake demand, total at the wheel rims of the car, "
        "positive retarding: the braking demand the electric brake leaves to the friction brake "
        "below the fade speed (for the vehicle's friction brake input)"),
       ("traction.braking_demand", "N", "Total braking demand |u| B(v), electric plus friction, positive "
        "retarding (0 unless braking)"),
       ("traction.electric_brake_effort", "N", "Electric braking effort at the rims the motors are set to, "
        "positive retarding (before the slip controller's reduction)"),
       ("traction.friction_brake_estimate", "N", "Friction brake force the blending expects from the "
        "demand through the brake cylinder model (blending.friction_time_constant)"),
       ("traction.demand", "1", "Demand u in -1..1 the drives follow: the command, or the speed "
        "controller's output in speed mode")]
    + [(BRAKE_DEMAND_PATTERN.format(k), "1", f"Friction brake demand of wheelset {k} as a fraction of "
        "the full-service brake cylinder pressure (0..1), for the vehicle's friction brake input; the "
        "same on every wheelset") for k in range(1, N_MOTORS + 1)]
    + [(f"motor{j}.slip_torque_fraction", "1", f"Torque fraction k of motor {j} set by the slip "
        "controller (1 without slip)") for j in range(1, N_MOTORS + 1)]
)
OUTPUT_NAMES = [o[0] for o in OUTPUTS]
#: the order of :meth:`TractionModel.set_input_vector`'s values (the FMU's inputs)
INPUT_ORDER = ROTOR_SPEED.names() + [COMMAND.name(), SPEED_SETPOINT[0]] + [n for n, _, _ in SLIP_INPUTS]

#: :meth:`TractionModel.step_values` (its Python path): the inputs as a run of native float64
_INPUT_RUN = struct.Struct(f"@{len(INPUT_ORDER)}d")
_FLOAT64 = np.dtype(np.float64)
_DT = int(TS.DT)
assert len(INPUT_ORDER) == K.N_IN and len(OUTPUTS) == K.N_OUT

#: The common step compiled, for a caller that steps a model with its values in one float64
#: array (the FMU face) and wants no Python frame between: ``step_compiled(values,
#: model.packed, dt, first_input, first_output)`` is :meth:`TractionModel.step_values`
#: when it returns 0; when it returns 1 it has changed nothing, and the caller calls
#: :meth:`TractionModel.step_values` (which then takes the Python path).
step_compiled = K.step_values


def _floats(x) -> list:
    """Four inputs as a list of floats (from a list, a tuple or an array)."""
    if type(x) is list:
        return [float(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.reshape(-1).tolist()
    return np.asarray(x, dtype=float).reshape(-1).tolist()


def _scalar(slot: TS, doc: str) -> property:
    """An attribute stored in the model's array at ``slot`` (read as a Python float)."""
    i = int(slot)           # a plain int indexes faster than the IntEnum member

    def get(self):
        return self.packed.item(i)

    def set(self, x):
        self.packed[i] = x

    return property(get, set, doc=doc)


def _flag(slot: TS, doc: str) -> property:
    """A bool attribute stored as 1.0 / 0.0 at ``slot``."""
    i = int(slot)

    def get(self):
        return self.packed.item(i) != 0.0

    def set(self, x):
        self.packed[i] = 1.0 if x else 0.0

    return property(get, set, doc=doc)


def _four(slot: TS, doc: str) -> property:
    """Four values of motors / wheelsets 1..4 from ``slot`` (read as a list of floats)."""
    i, j = int(slot), int(slot) + N_MOTORS

    def get(self):
        return self.packed[i:j].tolist()

    def set(self, x):
        self.packed[i:j] = x

    return property(get, set, doc=doc)


#: the parameters in the model's array: (attribute, slot, parameter name)
_PARAMETER_SLOTS = (
    ("f0", TS.F0, "traction.max_effort"), ("v1", TS.V1, "traction.knee_speed"),
    ("v_max", TS.V_MAX, "traction.max_speed"), ("v_ramp", TS.V_RAMP, "traction.ramp_speed"),
    ("f_min", TS.F_MIN, "traction.ramp_start_fraction"), ("radius", TS.RADIUS, "wheel.radius"),
    ("efficiency", TS.EFFICIENCY, "gear.efficiency"), ("tau", TS.TAU, "motor.torque_time_constant"),
    ("tau_v", TS.TAU_V, "traction.speed_filter_time_constant"),
    ("kp", TS.KP, "speed_control.proportional_gain"), ("ki", TS.KI, "speed_control.integral_gain"),
    ("b0", TS.B0, "electric_brake.max_effort"), ("v_base", TS.V_BASE, "electric_brake.base_speed"),
    ("v_fade", TS.V_FADE, "electric_brake.fade_speed"),
    ("v_fade_end", TS.V_FADE_END, "electric_brake.fade_end_speed"),
    ("tau_b", TS.TAU_B, "blending.friction_time_constant"), ("dead_b", TS.DEAD_B, "blending.friction_dead_time"),
    ("friction_full", TS.FRICTION_FULL, "blending.friction_full_effort"),
    ("slip_threshold", TS.SLIP_THRESHOLD, "slip_control.threshold"),
    ("slip_down", TS.SLIP_DOWN, "slip_control.reduction_rate"),
    ("slip_up", TS.SLIP_UP, "slip_control.recovery_rate"),
    ("slip_min", TS.SLIP_MIN, "slip_control.min_torque_fraction"),
)


class TractionModel:
    """Traction and braking characteristics, controllers and torque response of the four drives.

    ``params``: overrides of the defaults by parameter name (validated; a refused value
    raises :class:`~fmus.common.parameters.ParameterError` naming it).
    """

    def __init__(self, params=None):
        self.parameters = traction_parameters(params)
        v = self.parameters.values
        #: parameters, inputs and state, one float64 array (slots kernels.TS)
        self.packed = np.zeros(len(TS))
        for _, slot, name in _PARAMETER_SLOTS:
            self.packed[slot] = float(v[name])
        self.ratio = float(v["gear.gear_teeth"]) / float(v["gear.pinion_teeth"])
        self.speed_mode = int(v["traction.mode"]) == MODE_SPEED
        self.slip_on = int(v["slip_control.enabled"]) == 1
        self.speed_filtered = 0.0
        self.rotor_speed = [0.0] * N_MOTORS
        self.slip_velocity = [0.0] * N_MOTORS
        self.command = 1.0
        self.speed_setpoint = 0.0
        self.torque = [0.0] * N_MOTORS
        self.slip_fraction = [1.0] * N_MOTORS
        self._slip_engaged = False
        self.integrator = 0.0
        self.demand = 1.0
        self.braking_demand = 0.0
        self.electric_brake = 0.0
        self.friction_demand = 0.0
        self.friction_estimate = 0.0
        self.brake_fraction = 0.0           # the demand d sent (0..1)
        self._cylinder = 0.0                # the modelled cylinder state b (0..1)
        self._sent: deque = deque()         # (time, d) changes of the demand sent, for the dead time
        self.packed[TS.N_SENT] = 0.0        # its length, for the compiled step
        self.time = 0.0
        self.packed[TS.DT] = math.nan       # no step size yet (its decay factors: advance)
        self._initialized = False

    # -- the array's attributes (the parameters': after the class) ------------------------
    ratio = _scalar(TS.RATIO, "gear ratio z_g / z_p")
    speed_mode = _flag(TS.SPEED_MODE, "speed mode (traction.mode = 1)")
    slip_on = _flag(TS.SLIP_ON, "slip controller on (slip_control.enabled = 1)")
    rotor_speed = _four(TS.ROTOR_SPEED, "rotor speeds of motors 1..4 held over the step [rad/s]")
    slip_velocity = _four(TS.SLIP_VELOCITY, "slip velocities of wheelsets 1..4 held over the step [m/s]")
    command = _scalar(TS.COMMAND, "the input 'command' (-1..1)")
    speed_setpoint = _scalar(TS.SPEED_SETPOINT, "the speed set point [m/s]")
    speed_filtered = _scalar(TS.SPEED_FILTERED, "the filtered speed estimate [m/s]")
    torque = _four(TS.TORQUE, "torques of motors 1..4 [N m]")
    slip_fraction = _four(TS.SLIP_FRACTION, "slip controller's torque fractions of motors 1..4")
    _slip_engaged = _flag(TS.SLIP_ENGAGED, "a torque fraction below 1")
    integrator = _scalar(TS.INTEGRATOR, "speed controller's integrator I")
    demand = _scalar(TS.DEMAND, "the demand u the drives follow (-1..1)")
    braking_demand = _scalar(TS.BRAKING_DEMAND, "total braking demand [N]")
    electric_brake = _scalar(TS.ELECTRIC_BRAKE, "electric braking effort [N]")
    friction_demand = _scalar(TS.FRICTION_DEMAND, "friction brake demand [N]")
    friction_estimate = _scalar(TS.FRICTION_ESTIMATE, "friction force expected from the cylinder model [N]")
    brake_fraction = _scalar(TS.BRAKE_FRACTION, "the brake demand d sent (0..1)")
    _cylinder = _scalar(TS.CYLINDER, "the modelled cylinder state b (0..1)")
    time = _scalar(TS.TIME, "model time [s]")
    _initialized = _flag(TS.INITIALIZED, "initialize() ran")

    @property
    def _dt(self):
        """The step size the decay factors are for (None before the first step)."""
        dt = float(self.packed[TS.DT])
        return None if math.isnan(dt) else dt

    # -- the characteristics -----------------------------------------------------------
    def _effort(self, v: float) -> float:
        """F(v) at full command for one speed."""
        return K.effort(self.packed, float(v))

    def _braking(self, v: float) -> float:
        """B(v), the braking characteristic at full braking command [N, positive retarding]."""
        return K.braking(self.packed, float(v))

    def _fade(self, v: float) -> float:
        """Share of the braking demand the fade schedule gives the electric brake (0..1)."""
        return K.fade(self.packed, float(v))

    def effort_curve(self, speed):
        """Tractive effort F(v) at full command [N] (float, or array for an array ``speed``)."""
        if np.ndim(speed) == 0:
            return self._effort(float(speed))
        v = np.asarray(speed, dtype=float)
        return np.array([self._effort(float(x)) for x in v.reshape(-1)]).reshape(v.shape)

    def braking_curve(self, speed):
        """Braking characteristic B(v) at full braking command [N, positive retarding]."""
        if np.ndim(speed) == 0:
            return self._braking(float(speed))
        v = np.asarray(speed, dtype=float)
        return np.array([self._braking(float(x)) for x in v.reshape(-1)]).reshape(v.shape)

    def fade_curve(self, speed):
        """The electric brake's share fade(v) of the braking demand (0..1), steady state."""
        if np.ndim(speed) == 0:
            return self._fade(float(speed))
        v = np.asarray(speed, dtype=float)
        return np.array([self._fade(float(x)) for x in v.reshape(-1)]).reshape(v.shape)

    def tractive_effort(self, speed, command: float = 1.0):
        """Tractive effort at the rims for ``command`` (0..1) [N]."""
        return command * self.effort_curve(speed)

    def torque_for_effort(self, effort):
        """Set point of each motor [N m] for a total rim effort [N]."""
        return np.asarray(effort, dtype=float) * self.radius / (N_MOTORS * self.ratio * self.efficiency)

    def effort_for_torque(self, torque_per_motor):
        """Total rim effort [N] the four motors deliver through the gears at ``torque_per_motor``."""
        return np.asarray(torque_per_motor, dtype=float) * N_MOTORS * self.ratio * self.efficiency / self.radius

    def speed_from_rotors(self, rotor_speed) -> float:
        """Speed estimate from the rotor speeds [m/s]: mean(omega_r) R_0 / i."""
        w = rotor_speed if type(rotor_speed) is list else \
            np.asarray(rotor_speed, dtype=float).reshape(-1).tolist()
        return sum(w) / len(w) * self.radius / self.ratio

    # -- inputs --------------------------------------------------------------------------
    def set_inputs(self, rotor_speed=None, command=None, speed_setpoint=None, slip_velocity=None) -> None:
        """Rotor speeds of motors 1..4 [rad/s], the demand ``command`` (-1..1), the speed set
        point [m/s] and the slip velocities of wheelsets 1..4 [m/s]."""
        if rotor_speed is not None:
            w = _floats(rotor_speed)
            if len(w) != N_MOTORS:
                raise ModelInputError(f"rotor_speed needs {N_MOTORS} values, got {len(w)}")
            if not math.isfinite(sum(w)):       # a sum is finite when every term is (or overflows)
                for i, x in enumerate(w):
                    if not math.isfinite(x):
                        raise ModelInputError(f"input '{ROTOR_SPEED.name(i + 1)}' = {x!r} is not finite; refused")
            self.rotor_speed = w
        if command is not None:
            c = float(command)
            lo, hi = COMMAND_BOUNDS
            if not (math.isfinite(c) and lo <= c <= hi):
                raise ModelInputError(f"input '{COMMAND.name()}' = {command!r} is outside -1..1 "
                                      "(demand as a fraction of the traction characteristic, > 0, or of the "
                                      "braking characteristic, < 0); refused")
            self.command = c
        if speed_setpoint is not None:
            s = float(speed_setpoint)
            if not math.isfinite(s):
                raise ModelInputError(f"input '{SPEED_SETPOINT[0]}' = {speed_setpoint!r} is not finite; refused")
            self.speed_setpoint = s
        if slip_velocity is not None:
            w = _floats(slip_velocity)
            if len(w) != N_MOTORS:
                raise ModelInputError(f"slip_velocity needs {N_MOTORS} values, got {len(w)}")
            if not math.isfinite(sum(w)):
                for j, x in enumerate(w):
                    if not math.isfinite(x):
                        raise ModelInputError(f"input '{SLIP_INPUTS[j][0]}' = {x!r} is not finite; refused")
            self.slip_velocity = w

    # -- evolution -----------------------------------------------------------------------
    @property
    def speed(self) -> float:
        return self.speed_from_rotors(self.rotor_speed)

    def _controller_output(self) -> float:
        """u = clip(K_p e + I, -1, 1) at the current speed estimate and integrator."""
        return K.controller_output(self.packed)

    def _brake_shares(self, u: float, v: float) -> None:
        """Braking demand, friction demand and electric share for the demand u < 0 at speed v
        (friction_estimate as it stands); u >= 0: all zero."""
        K.brake_shares(self.packed, float(u), float(v))

    def set_point(self, speed: float | None = None) -> list:
        """Torque set point of each motor [N m] at ``speed`` (default: the filtered estimate),
        for the current demand, slip fractions and friction estimate."""
        v = self.speed_filtered if speed is None else float(speed)
        return list(K.set_point4(self.packed, v))

    def initialize(self, time: float = 0.0) -> None:
        """Torques at the start time: the set point, or zero when a torque lag is on; the
        speed filter starts at the speed estimated from the start inputs; in speed mode the
        integrator starts so that the demand is the ``command`` start value; the friction
        estimate starts at the friction demand (the brake applied in steady state)."""
        self.time = float(time)
        K.initialize(self.packed)
        self._sent = deque([(-math.inf, self.brake_fraction)])
        self.packed[TS.N_SENT] = len(self._sent)
        self._initialized = True

    def advance(self, dt: float) -> None:
        """Advance the torques over one step with the set point of the current inputs."""
        s = self.packed
        if dt != s.item(_DT):
            self._set_step(dt)
        if not self._initialized:
            raise ModelInputError("advance: initialize() was not called")
        dt = float(dt)
        # the speed filter and the demand, then slip control, set point, brake demand sent,
        # torques; between them, when the cylinder is in use, the friction force the demand
        # sent so far produces over this step: the vehicle holds the demand it received at
        # the start of the step, delayed by the dead time
        if K.advance_common(s, dt):
            self._model_cylinder(dt)
            K.advance_torque(s, dt)

    def _set_step(self, dt: float) -> None:
        """The decay factors of the step size ``dt`` (a positive finite number), computed once."""
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ModelInputError(f"communication step {dt!r} s must be a positive finite number")
        s = self.packed
        s[TS.DECAY_V] = math.exp(-dt / self.tau_v) if self.tau_v != 0.0 else 0.0
        s[TS.DECAY_T] = math.exp(-dt / self.tau) if self.tau != 0.0 else 0.0
        s[TS.DT] = dt

    def set_input_vector(self, x) -> None:
        """All inputs at once, in the FMU's order (:data:`INPUT_ORDER`): rotor speeds 1..4,
        ``command``, the speed set point, slip velocities 1..4 (a list of finite floats: the
        FMU refuses a non-finite input before it steps); ``command`` checked as in
        :meth:`set_inputs`."""
        c = x[4]
        if c != self.command:
            lo, hi = COMMAND_BOUNDS
            if not lo <= c <= hi:
                self.set_inputs(command=c)     # refuses it, naming it
            self.command = c
        s = self.packed
        s[TS.ROTOR_SPEED:TS.ROTOR_SPEED + N_MOTORS] = x[0:4]
        s[TS.SPEED_SETPOINT] = x[5]
        s[TS.SLIP_VELOCITY:TS.SLIP_VELOCITY + N_MOTORS] = x[6:10]

    def _fraction(self, force: float) -> float:
        """The brake demand fraction d for a friction demand [N] (0..1)."""
        return K.fraction(self.packed, float(force))

    def _model_cylinder(self, dt: float) -> None:
        """Advance the modelled brake cylinder b over [time, time + dt] (see module docstring)."""
        sent = self._sent
        d = self.brake_fraction
        if d != sent[-1][1]:
            sent.append((self.time, d))
        t = self.time - self.dead_b + 1e-12
        while len(sent) > 1 and sent[1][0] <= t:
            sent.popleft()
        target = sent[0][1]
        if self.tau_b > 0.0:
            self._cylinder = target + (self._cylinder - target) * math.exp(-dt / self.tau_b)
        else:
            self._cylinder = target
        self.friction_estimate = self.friction_full * self._cylinder
        self.packed[TS.N_SENT] = len(sent)

    # -- outputs -------------------------------------------------------------------------
    def output_values(self) -> list:
        """Outputs in the order of :data:`OUTPUT_NAMES`."""
        out = np.empty(K.N_OUT)
        K.pack_outputs(self.packed, out, 0)
        return out.tolist()

    def step_values(self, dt: float, values: np.ndarray, first_input: int, first_output: int) -> None:
        """For a caller that keeps its values in one C-contiguous float64 array (the FMU
        face): the inputs from ``values[first_input:first_input + 10]`` (:data:`INPUT_ORDER`,
        finite, as :meth:`set_input_vector` takes them), :meth:`advance` by ``dt``, the
        outputs to ``values[first_output:first_output + 19]`` (:data:`OUTPUT_NAMES` order),
        both read and written in place: one compiled call (kernels.step_values) unless the
        step needs Python (a new step size, a refused ``command``, the brake cylinder)."""
        if values.dtype != _FLOAT64 or values.ndim != 1:
            raise TypeError(f"step_values needs a 1-d float64 array, got {values.ndim}-d {values.dtype}")
        s = self.packed
        if K.step_values(values, s, dt, first_input, first_output) == 0:
            return
        n = len(values)
        if not (0 <= first_input <= n - K.N_IN and 0 <= first_output <= n - K.N_OUT):
            raise IndexError(f"step_values: {K.N_IN} inputs from {first_input} and {K.N_OUT} outputs from "
                             f"{first_output} do not lie within the {n} values")
        if dt != s[TS.DT] and dt > 0.0 and math.isfinite(dt) and self._initialized:
            self._set_step(dt)                          # a new step size: its decay factors
            if K.step_values(values, s, dt, first_input, first_output) == 0:
                return
        self.set_input_vector(list(_INPUT_RUN.unpack_from(values, 8 * first_input)))
        self.advance(dt)
        K.pack_outputs(self.packed, values, first_output)

    def outputs(self) -> dict:
        return dict(zip(OUTPUT_NAMES, self.output_values()))


for _attr, _slot, _name in _PARAMETER_SLOTS:
    setattr(TractionModel, _attr, _scalar(_slot, f"parameter '{_name}' (in the model's array)"))
del _attr, _slot, _name
