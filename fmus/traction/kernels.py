"""Compiled steps of the traction model (numba, cached on disk; no fastmath).

The traction model (model.py) keeps its parameters and state in one float64 array
(``TractionModel.packed``, slots :class:`TS`); the functions here are its arithmetic, written
in the order of operations of the model's equations (model.py's docstring) so that every
result is the same IEEE double whether a step runs here or, for the parts that stay in
Python (the friction estimate's dead-time queue, the exponential decay factors), there.

:func:`step_values` is the FMU's common step: the inputs read from and the outputs written
to the FMU's value array in place, one call with five arguments. It declines (returns 1,
nothing changed) whenever the step needs Python: another step size than the last (its
decay factors), a ``command`` outside -1..1 (refused with its message there), the model
not initialised, or the modelled brake cylinder in use (its dead-time queue).
"""
from __future__ import annotations

from enum import auto

from numba import njit

from ..common.slots import Slots

#: number of motors (one per wheelset), as the interface fixes it
N = 4


class TS(Slots):
    """Slots of the traction model's array: parameters (fixed at construction), then the
    inputs held over the step, then the state. Four consecutive slots from ``ROTOR_SPEED``,
    ``SLIP_VELOCITY``, ``TORQUE`` and ``SLIP_FRACTION`` hold motors / wheelsets 1..4."""

    # -- parameters (model.py: the attribute of the same meaning) ------------------------
    F0 = auto()                 # f0 [N]
    V1 = auto()                 # v1 [m/s]
    V_MAX = auto()              # v_max [m/s]
    V_RAMP = auto()             # v_ramp [m/s]
    F_MIN = auto()              # f_min [1]
    RATIO = auto()              # gear ratio z_g / z_p [1]
    RADIUS = auto()             # wheel radius [m]
    EFFICIENCY = auto()         # gear efficiency [1]
    TAU = auto()                # torque time constant [s]
    TAU_V = auto()              # speed filter time constant [s]
    SPEED_MODE = auto()         # 1.0: speed mode, 0.0: command mode
    KP = auto()                 # [s/m]
    KI = auto()                 # [s2/m]
    B0 = auto()                 # [N]
    V_BASE = auto()             # [m/s]
    V_FADE = auto()             # [m/s]
    V_FADE_END = auto()         # [m/s]
    TAU_B = auto()              # [s]
    DEAD_B = auto()             # [s]
    FRICTION_FULL = auto()      # [N]
    SLIP_ON = auto()            # 1.0: slip control on
    SLIP_THRESHOLD = auto()     # [m/s]
    SLIP_DOWN = auto()          # [1/s]
    SLIP_UP = auto()            # [1/s]
    SLIP_MIN = auto()           # [1]
    # -- inputs ----------------------------------------------------------------------------
    ROTOR_SPEED = auto()        # [rad/s], motors 1..4
    _ROTOR_SPEED_2 = auto()
    _ROTOR_SPEED_3 = auto()
    _ROTOR_SPEED_4 = auto()
    COMMAND = auto()            # [1]
    SPEED_SETPOINT = auto()     # [m/s]
    SLIP_VELOCITY = auto()      # [m/s], wheelsets 1..4
    _SLIP_VELOCITY_2 = auto()
    _SLIP_VELOCITY_3 = auto()
    _SLIP_VELOCITY_4 = auto()
    # -- state -----------------------------------------------------------------------------
    SPEED_FILTERED = auto()     # [m/s]
    TORQUE = auto()             # [N m], motors 1..4
    _TORQUE_2 = auto()
    _TORQUE_3 = auto()
    _TORQUE_4 = auto()
    SLIP_FRACTION = auto()      # [1], motors 1..4
    _SLIP_FRACTION_2 = auto()
    _SLIP_FRACTION_3 = auto()
    _SLIP_FRACTION_4 = auto()
    SLIP_ENGAGED = auto()       # 1.0 while a fraction is below 1
    INTEGRATOR = auto()         # [1]
    DEMAND = auto()             # [1]
    BRAKING_DEMAND = auto()     # [N]
    ELECTRIC_BRAKE = auto()     # [N]
    FRICTION_DEMAND = auto()    # [N]
    FRICTION_ESTIMATE = auto()  # [N]
    BRAKE_FRACTION = auto()     # the demand d sent (0..1)
    CYLINDER = auto()           # the modelled cylinder state b (0..1)
    N_SENT = auto()             # entries of the model's dead-time queue
    TIME = auto()               # [s]
    DT = auto()                 # the step size of the decay factors [s] (NaN: none yet)
    DECAY_V = auto()            # exp(-dt / tau_v), 0 when tau_v = 0
    DECAY_T = auto()            # exp(-dt / tau), 0 when tau = 0
    INITIALIZED = auto()        # 1.0 once initialize() ran


#: the outputs :func:`pack_outputs` writes, in model.OUTPUT_NAMES order
N_OUT = 19
#: the inputs :func:`step_values` reads, in model.INPUT_ORDER order
N_IN = 10


@njit(cache=True)
def effort(s, v):
    """F(v) at full command [N] (model._effort)."""
    if v < s[TS.V_RAMP]:
        v = 0.0 if 0.0 > v else v               # max(v, 0.0), as Python's max
        return s[TS.F0] * (s[TS.F_MIN] + (1.0 - s[TS.F_MIN]) * v / s[TS.V_RAMP])
    if v <= s[TS.V1]:
        return s[TS.F0]
    if v < s[TS.V_MAX]:
        return s[TS.F0] * s[TS.V1] / v
    return 0.0


@njit(cache=True)
def braking(s, v):
    """B(v) at full braking command [N, positive retarding] (model._braking)."""
    if v <= s[TS.V_BASE]:
        return s[TS.B0]
    return s[TS.B0] * s[TS.V_BASE] / v


@njit(cache=True)
def fade(s, v):
    """The electric brake's share of the braking demand (0..1) (model._fade)."""
    if v >= s[TS.V_FADE]:
        return 1.0
    if v <= s[TS.V_FADE_END]:
        return 0.0
    return (v - s[TS.V_FADE_END]) / (s[TS.V_FADE] - s[TS.V_FADE_END])


@njit(cache=True)
def controller_output(s):
    """u = clip(K_p e + I, -1, 1) at the filtered speed and the integrator."""
    u = s[TS.KP] * (s[TS.SPEED_SETPOINT] - s[TS.SPEED_FILTERED]) + s[TS.INTEGRATOR]
    return -1.0 if u < -1.0 else (1.0 if u > 1.0 else u)


@njit(cache=True)
def brake_shares(s, u, v):
    """Braking, friction and electric demands for the demand u at speed v, with the
    friction estimate as it stands (u >= 0: all zero)."""
    if u >= 0.0:
        s[TS.BRAKING_DEMAND] = 0.0
        s[TS.FRICTION_DEMAND] = 0.0
        s[TS.ELECTRIC_BRAKE] = 0.0
        return
    v = 0.0 if 0.0 > v else v
    d = -u * braking(s, v)
    f = fade(s, v)
    s[TS.BRAKING_DEMAND] = d
    s[TS.FRICTION_DEMAND] = d * (1.0 - f)
    e = d - s[TS.FRICTION_ESTIMATE]
    cap = d if v >= s[TS.V_FADE_END] else d * v / s[TS.V_FADE_END]
    s[TS.ELECTRIC_BRAKE] = 0.0 if e < 0.0 else (cap if e > cap else e)


@njit(cache=True)
def set_point4(s, v):
    """Torque set point of each motor [N m] (four values) at the speed v for the demand,
    slip fractions and friction estimate, the braking shares updated (model.set_point)."""
    u = s[TS.DEMAND]
    if u >= 0.0:
        if s[TS.BRAKING_DEMAND] != 0.0 or s[TS.ELECTRIC_BRAKE] != 0.0 or s[TS.FRICTION_DEMAND] != 0.0:
            brake_shares(s, u, v)
        f = u * effort(s, v)
        t = f * s[TS.RADIUS] / (N * s[TS.RATIO] * s[TS.EFFICIENCY])
    else:
        brake_shares(s, u, v)
        t = -s[TS.ELECTRIC_BRAKE] * s[TS.RADIUS] * s[TS.EFFICIENCY] / (N * s[TS.RATIO])
    return (t * s[TS.SLIP_FRACTION], t * s[TS.SLIP_FRACTION + 1], t * s[TS.SLIP_FRACTION + 2],
            t * s[TS.SLIP_FRACTION + 3])


@njit(cache=True)
def fraction(s, force):
    """The brake demand fraction d for a friction demand [N] (0..1)."""
    d = force / s[TS.FRICTION_FULL]
    return 0.0 if d <= 0.0 else (1.0 if d > 1.0 else d)


@njit(cache=True)
def cylinder_in_use(s):
    """Whether the step must model the brake cylinder (the dead-time queue, in Python)."""
    return s[TS.CYLINDER] != 0.0 or s[TS.BRAKE_FRACTION] != 0.0 or s[TS.N_SENT] > 1.0


@njit(cache=True)
def initialize(s):
    """The state at the start from the inputs held (model.initialize, but the time and the
    dead-time queue): the speed filter at the speed estimate, slip fractions 1, in speed
    mode the integrator bumpless at the ``command``, the friction brake applied in steady
    state, the torques at the set point (zero with a torque lag)."""
    acc = 0.0
    for j in range(N):
        acc += s[TS.ROTOR_SPEED + j]
    s[TS.SPEED_FILTERED] = acc / N * s[TS.RADIUS] / s[TS.RATIO]
    for j in range(N):
        s[TS.SLIP_FRACTION + j] = 1.0
    s[TS.SLIP_ENGAGED] = 0.0
    if s[TS.SPEED_MODE] != 0.0:
        i = s[TS.COMMAND] - s[TS.KP] * (s[TS.SPEED_SETPOINT] - s[TS.SPEED_FILTERED])
        s[TS.INTEGRATOR] = -1.0 if i < -1.0 else (1.0 if i > 1.0 else i)
        s[TS.DEMAND] = controller_output(s)
    else:
        s[TS.DEMAND] = s[TS.COMMAND]
    s[TS.FRICTION_ESTIMATE] = 0.0
    brake_shares(s, s[TS.DEMAND], s[TS.SPEED_FILTERED])
    s[TS.BRAKE_FRACTION] = fraction(s, s[TS.FRICTION_DEMAND])
    s[TS.CYLINDER] = s[TS.BRAKE_FRACTION]
    s[TS.FRICTION_ESTIMATE] = s[TS.FRICTION_FULL] * s[TS.CYLINDER]
    brake_shares(s, s[TS.DEMAND], s[TS.SPEED_FILTERED])
    if s[TS.TAU] == 0.0:
        t0, t1, t2, t3 = set_point4(s, s[TS.SPEED_FILTERED])
    else:
        t0 = t1 = t2 = t3 = 0.0
    s[TS.TORQUE] = t0
    s[TS.TORQUE + 1] = t1
    s[TS.TORQUE + 2] = t2
    s[TS.TORQUE + 3] = t3


@njit(cache=True)
def advance_demand(s, dt):
    """First part of a step of ``dt`` (decay factors of ``dt`` in place): the speed filter
    and the demand (speed controller or command). Returns whether the cylinder must be
    modelled before :func:`advance_torque`."""
    acc = 0.0
    for j in range(N):
        acc += s[TS.ROTOR_SPEED + j]
    v = acc / N * s[TS.RADIUS] / s[TS.RATIO]
    if s[TS.TAU_V] == 0.0:
        s[TS.SPEED_FILTERED] = v
    else:
        s[TS.SPEED_FILTERED] = v + (s[TS.SPEED_FILTERED] - v) * s[TS.DECAY_V]
    if s[TS.SPEED_MODE] != 0.0:
        e = s[TS.SPEED_SETPOINT] - s[TS.SPEED_FILTERED]
        u = s[TS.KP] * e + s[TS.INTEGRATOR]
        if not ((u >= 1.0 and e > 0.0) or (u <= -1.0 and e < 0.0)):
            i = s[TS.INTEGRATOR] + s[TS.KI] * e * dt
            s[TS.INTEGRATOR] = -1.0 if i < -1.0 else (1.0 if i > 1.0 else i)
        s[TS.DEMAND] = controller_output(s)
    else:
        s[TS.DEMAND] = s[TS.COMMAND]
    return cylinder_in_use(s)


@njit(cache=True)
def advance_torque(s, dt):
    """Second part of the step (after the friction estimate): slip control, the set point,
    the brake fraction sent, the torque response; the time advanced by ``dt``."""
    if s[TS.SLIP_ON] != 0.0:
        th = s[TS.SLIP_THRESHOLD]
        slipping = s[TS.SLIP_ENGAGED] != 0.0
        for j in range(N):
            w = s[TS.SLIP_VELOCITY + j]
            if w > th or w < -th:
                slipping = True
        if slipping:
            lowest = 1.0
            for j in range(N):
                k = s[TS.SLIP_FRACTION + j]
                if abs(s[TS.SLIP_VELOCITY + j]) > th:
                    x = k - s[TS.SLIP_DOWN] * dt
                    k = s[TS.SLIP_MIN] if x < s[TS.SLIP_MIN] else x
                elif k < 1.0:
                    x = k + s[TS.SLIP_UP] * dt
                    k = 1.0 if x > 1.0 else x
                s[TS.SLIP_FRACTION + j] = k
                if k < lowest:
                    lowest = k
            s[TS.SLIP_ENGAGED] = 1.0 if lowest < 1.0 else 0.0
    t0, t1, t2, t3 = set_point4(s, s[TS.SPEED_FILTERED])
    fd = s[TS.FRICTION_DEMAND]
    s[TS.BRAKE_FRACTION] = fraction(s, fd) if fd != 0.0 else 0.0
    if s[TS.TAU] == 0.0:
        s[TS.TORQUE] = t0
        s[TS.TORQUE + 1] = t1
        s[TS.TORQUE + 2] = t2
        s[TS.TORQUE + 3] = t3
    else:
        decay = s[TS.DECAY_T]
        s[TS.TORQUE] = t0 + (s[TS.TORQUE] - t0) * decay
        s[TS.TORQUE + 1] = t1 + (s[TS.TORQUE + 1] - t1) * decay
        s[TS.TORQUE + 2] = t2 + (s[TS.TORQUE + 2] - t2) * decay
        s[TS.TORQUE + 3] = t3 + (s[TS.TORQUE + 3] - t3) * decay
    s[TS.TIME] += dt


@njit(cache=True)
def advance_common(s, dt):
    """:func:`advance_demand`, then :func:`advance_torque` unless the cylinder must be
    modelled between them: returns 1 then (the second part left to the caller), else 0."""
    if advance_demand(s, dt):
        return 1
    advance_torque(s, dt)
    return 0


@njit(cache=True)
def pack_outputs(s, out, first):
    """The outputs (model.OUTPUT_NAMES order) into ``out[first:first + 19]``."""
    total = 0.0
    for j in range(N):
        total += s[TS.TORQUE + j]
    if total >= 0.0:
        eff = total * s[TS.RATIO] * s[TS.EFFICIENCY] / s[TS.RADIUS]
    else:
        eff = total * s[TS.RATIO] / (s[TS.EFFICIENCY] * s[TS.RADIUS])
    for j in range(N):
        out[first + j] = s[TS.TORQUE + j]
    out[first + 4] = eff
    out[first + 5] = s[TS.SPEED_FILTERED]
    out[first + 6] = s[TS.FRICTION_DEMAND]
    out[first + 7] = s[TS.BRAKING_DEMAND]
    out[first + 8] = s[TS.ELECTRIC_BRAKE]
    out[first + 9] = s[TS.FRICTION_ESTIMATE]
    out[first + 10] = s[TS.DEMAND]
    d = s[TS.BRAKE_FRACTION]
    for j in range(N):
        out[first + 11 + j] = d
        out[first + 15 + j] = s[TS.SLIP_FRACTION + j]


@njit(cache=True)
def step_values(values, s, dt, first_input, first_output):
    """The FMU's common step: the inputs from ``values[first_input:first_input + 10]``
    (model.INPUT_ORDER, finite: the FMU has checked them), a step of ``dt``, the outputs to
    ``values[first_output:first_output + 19]``. Returns 0 when done, 1 (nothing read or
    changed) when the step needs the model's Python path (see the module docstring) or
    either run does not lie within ``values``."""
    n = values.shape[0]
    if not (0 <= first_input <= n - N_IN and 0 <= first_output <= n - N_OUT):
        return 1
    if s[TS.INITIALIZED] == 0.0 or dt != s[TS.DT] or cylinder_in_use(s):
        return 1
    c = values[first_input + 4]
    if c != s[TS.COMMAND] and not (-1.0 <= c <= 1.0):
        return 1
    for j in range(N):
        s[TS.ROTOR_SPEED + j] = values[first_input + j]
        s[TS.SLIP_VELOCITY + j] = values[first_input + 6 + j]
    if c != s[TS.COMMAND]:     # as model.set_input_vector: -0.0 does not replace 0.0
        s[TS.COMMAND] = c
    s[TS.SPEED_SETPOINT] = values[first_input + 5]
    advance_common(s, dt)      # 0: the cylinder stays unused (advance_demand does not touch it)
    pack_outputs(s, values, first_output)
    return 0
