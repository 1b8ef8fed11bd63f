"""Traction model's compiled arithmetic (fmus/traction/kernels.py): the characteristics and
the torque set point are the model's equations in their order of operations, bit for bit;
the FMU's compiled step (model.step_compiled, model.step_values) gives the same bits as the
model's Python-driven step (set_input_vector, advance, output_values) through traction,
coasting, speed holding, slip control, blended braking with the brake cylinder and step
size changes; it declines, changing nothing, where the step needs Python; the model's
array survives pickling (the FMU state)."""
from __future__ import annotations

import math
import pickle
import struct

import numpy as np
import pytest

from fmus.common.errors import ModelInputError
from fmus.traction.model import INPUT_ORDER, OUTPUT_NAMES, TractionModel, step_compiled

KMH = 1 / 3.6
F0, V1, VMAX, VR, FMIN = 65e3, 20 * KMH, 80 * KMH, 2 * KMH, 0.1
B0, VB, VF, VE = 62e3, 50 * KMH, 8 * KMH, 3 * KMH
RATIO, R0, ETA = 107 / 20, 0.42, 0.975
FIRST_IN, FIRST_OUT = 3, 20          # where a caller's value array holds the inputs and outputs


def bits(values) -> list:
    return [struct.pack("<d", float(x)) for x in values]


def effort_in_python(v):
    """F(v) of the model's docstring, in the model's order of operations."""
    if v < VR:
        v = max(v, 0.0)
        return F0 * (FMIN + (1.0 - FMIN) * v / VR)
    if v <= V1:
        return F0
    if v < VMAX:
        return F0 * V1 / v
    return 0.0


SPEEDS = [-1.0, -0.0, 0.0, 1e-9, 0.1, VR * 0.5, VR, 0.9, VE, 1.5, VF, 3.0, V1, V1 * (1 + 1e-15), 9.7, VB,
          14.2, VMAX * 0.999, VMAX, 30.0]


def test_characteristics_are_the_equations_bit_for_bit():
    m = TractionModel()
    for v in SPEEDS:
        assert bits([m.effort_curve(v)]) == bits([effort_in_python(v)]), v
        assert bits([m.braking_curve(v)]) == bits([B0 if v <= VB else B0 * VB / v]), v
        fade = 1.0 if v >= VF else (0.0 if v <= VE else (v - VE) / (VF - VE))
        assert bits([m.fade_curve(v)]) == bits([fade]), v


@pytest.mark.parametrize("command", [1.0, 0.37, 0.0, -0.0])
def test_traction_set_point_is_the_equation_bit_for_bit(command):
    m = TractionModel()
    m.set_inputs(command=command)
    m.initialize()
    for v in SPEEDS:
        t = command * effort_in_python(v) * R0 / (4 * RATIO * ETA)
        assert bits(m.set_point(v)) == bits([t] * 4), v


def _inputs(n, v, command, setpoint=0.0, slip=(0.0, 0.0, 0.0, 0.0)):
    """The inputs of step n (INPUT_ORDER) for the speed v: four rotor speeds a little apart."""
    w = v / R0 * RATIO
    return [w * (1.0 + 1e-4 * math.sin(n + j)) for j in range(4)] + [command, setpoint] + list(slip)


def _scenario(name):
    """(parameters, start speed, f(n) -> (inputs, dt)) of a run of 1500 steps."""
    if name == "traction":            # ramp, constant effort and constant power; slip on wheelset 2
        def f(n):
            slip = (0.0, 0.6 if 300 <= n < 400 else 0.01, 0.0, -0.02)
            command = 1.0 if n < 1200 else (0.0 if n < 1350 else -0.0)    # -0.0 leaves 0.0 as it is
            return _inputs(n, 0.2 + 0.02 * n, command, slip=slip), 1e-3
        return {}, 0.2, f
    if name == "speed_mode":          # saturated, then holding; a torque lag
        def f(n):
            return _inputs(n, 8.0 + 0.5 * math.sin(n / 100), 0.2, setpoint=9.0 if n < 700 else 7.5), 1e-3
        return {"traction.mode": 1, "motor.torque_time_constant": 0.02}, 8.0, f
    if name == "braking":             # full braking through the fade to standstill: the cylinder
        def f(n):
            return _inputs(n, max(3.0 - 0.004 * n, 0.0), -1.0 if n < 1300 else -0.4), 1e-3
        return {}, 3.0, f
    if name == "step_sizes":          # the step size changes (new decay factors), coasting
        def f(n):
            return _inputs(n, 12.0, 0.5 if n < 500 else 0.0), (1e-4 if n % 400 < 200 else 2.5e-4)
        return {"traction.speed_filter_time_constant": 0.01}, 12.0, f
    raise KeyError(name)


@pytest.mark.parametrize("name", ["traction", "speed_mode", "braking", "step_sizes"])
def test_the_compiled_step_is_the_python_step_bit_for_bit(name):
    params, v0, inputs = _scenario(name)
    fmu, ref = TractionModel(params), TractionModel(params)
    for m in (fmu, ref):
        m.set_input_vector(inputs(0)[0])
        m.initialize()
    values = np.full(FIRST_OUT + len(OUTPUT_NAMES) + 2, 7.0)
    compiled = 0
    for n in range(1500):
        x, dt = inputs(n)
        values[FIRST_IN:FIRST_IN + len(INPUT_ORDER)] = x
        if step_compiled(values, fmu.packed, dt, FIRST_IN, FIRST_OUT) == 0:
            compiled += 1
        else:
            fmu.step_values(dt, values, FIRST_IN, FIRST_OUT)
        ref.set_input_vector(x)
        ref.advance(dt)
        assert bits(values[FIRST_OUT:FIRST_OUT + len(OUTPUT_NAMES)]) == bits(ref.output_values()), n
        assert bits(fmu.packed) == bits(ref.packed) and fmu.time == ref.time, n
    assert values[FIRST_OUT - 1] == values[FIRST_OUT + len(OUTPUT_NAMES)] == 7.0    # nothing else written
    # the compiled step takes the common steps; the cylinder's steps go to Python
    used = ref.outputs()
    if name == "braking":
        assert 0 < compiled < 1500 and used["traction.friction_brake_estimate"] > 0.0
    else:
        assert compiled >= 1500 - 10


def _braking_model():
    m = TractionModel()
    m.set_input_vector(_inputs(0, 1.5, -1.0))     # below the fade speed: the friction brake
    m.initialize()
    return m


@pytest.mark.parametrize("case", ["not initialized", "new step size", "command refused", "cylinder in use"])
def test_the_compiled_step_declines_and_changes_nothing(case):
    m = TractionModel() if case != "cylinder in use" else _braking_model()
    if case != "not initialized" and case != "cylinder in use":
        m.set_input_vector(_inputs(0, 5.0, 0.5))
        m.initialize()
        m.advance(1e-4)
    values = np.zeros(FIRST_OUT + len(OUTPUT_NAMES))
    values[FIRST_IN:FIRST_IN + len(INPUT_ORDER)] = _inputs(1, 5.0, 1.5 if case == "command refused" else 0.5)
    dt = 2e-4 if case == "new step size" else 1e-4
    state, before = m.packed.copy(), values.copy()
    assert step_compiled(values, m.packed, dt, FIRST_IN, FIRST_OUT) == 1
    assert bits(m.packed) == bits(state) and bits(values) == bits(before)
    if case == "command refused":          # the Python path refuses it, naming it
        with pytest.raises(ModelInputError, match=r"input 'command' = 1\.5 is outside -1\.\.1"):
            m.step_values(dt, values, FIRST_IN, FIRST_OUT)
    elif case == "not initialized":
        with pytest.raises(ModelInputError, match=r"initialize\(\) was not called"):
            m.step_values(dt, values, FIRST_IN, FIRST_OUT)
    else:
        m.step_values(dt, values, FIRST_IN, FIRST_OUT)
        assert m.time == pytest.approx(dt if case == "cylinder in use" else 1e-4 + dt, rel=1e-15)


def test_a_pickled_model_continues_bit_identical():
    """The FMU state pickles the model: its array and the dead-time queue, mid-braking."""
    a = _braking_model()
    for n in range(50):
        a.set_input_vector(_inputs(n, 1.5 - 0.01 * n, -1.0))
        a.advance(1e-3)
    assert len(a._sent) > 1 or a._cylinder != 0.0
    b = pickle.loads(pickle.dumps(a))
    for n in range(50, 150):
        for m in (a, b):
            m.set_input_vector(_inputs(n, 1.5 - 0.01 * n, -1.0 if n < 120 else 0.0))
            m.advance(1e-3)
        assert bits(a.output_values()) == bits(b.output_values()) and list(a._sent) == list(b._sent)


@pytest.mark.parametrize("first_input,first_output", [(-1, 20), (31, 20), (3, 22), (3, -1)])
def test_runs_outside_the_value_array_are_refused(first_input, first_output):
    """A caller's indices that put the inputs or the outputs outside its array: the compiled
    step writes nothing (it returns 1), step_values says so."""
    m = TractionModel()
    m.set_input_vector(_inputs(0, 5.0, 0.5))
    m.initialize()
    m.advance(1e-4)
    values = np.zeros(40)
    values[3:13] = _inputs(1, 5.0, 0.5)
    state, before = m.packed.copy(), values.copy()
    assert step_compiled(values, m.packed, 1e-4, first_input, first_output) == 1
    assert bits(m.packed) == bits(state) and bits(values) == bits(before)
    with pytest.raises(IndexError, match=rf"10 inputs from {first_input} and 19 outputs from {first_output} "
                                         r"do not lie within the 40 values"):
        m.step_values(1e-4, values, first_input, first_output)
    assert bits(m.packed) == bits(state)
