"""FMI face of the traction model: the interface variables (fmus/common/interface.py,
docs/interface.md), the traction FMU's own inputs (speed set point, wheelset slip
velocities) and outputs (friction brake demand, controller states), and the traction
parameters mapped onto TractionModel."""
from __future__ import annotations

from pathlib import Path

from ..common.interface import COMMAND, TRACTION_INPUTS
from ..runtime.slave import ArraySlave, SlaveError, Var, parameter_vars
from .model import (COMMAND_DESCRIPTION, INPUT_ORDER, OUTPUTS, SLIP_INPUTS, SPEED_SETPOINT, TractionModel,
                    step_compiled)
from .parameters import TRACTION_PARAMETERS


class TractionSlave(ArraySlave):
    """Traction FMU: traction and braking characteristics, speed and slip control; inputs
    ``command``, rotor speeds, speed set point, slip velocities; motor torques and the
    friction brake demand out."""

    defaults_file = Path(__file__).with_name("defaults.json")

    @classmethod
    def declare_variables(cls, defaults=None):
        defaults = defaults or {}
        rows = parameter_vars(TRACTION_PARAMETERS, defaults)
        for sig in TRACTION_INPUTS:   # rotor speeds, command; start: the build's or the interface's
            text = COMMAND_DESCRIPTION if sig is COMMAND else None
            rows += [Var(sig.name(n), "input", sig.unit, text or sig.describe(n),
                         float(defaults.get(sig.name(n), sig.start))) for n in sig.numbers]
        rows += [Var(name, "input", unit, text, float(defaults.get(name, 0.0)))
                 for name, unit, text in [SPEED_SETPOINT] + SLIP_INPUTS]
        rows += [Var(name, "output", unit, text, 0.0) for name, unit, text in OUTPUTS]
        return rows

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.model = None
        vrs = [self._index[n] for n in INPUT_ORDER]
        assert vrs == list(range(vrs[0], vrs[0] + len(vrs))), "the inputs are declared in INPUT_ORDER"
        self._inputs = slice(vrs[0], vrs[0] + len(vrs))     # one slice of the value array
        self._output_vrs = [self._index[o[0]] for o in OUTPUTS]
        assert self._output_vrs == list(range(self._output_vrs[0], self._output_vrs[0] + len(OUTPUTS))), \
            "the outputs are declared in OUTPUTS order"
        self._outputs = slice(self._output_vrs[0], self._output_vrs[0] + len(OUTPUTS))
        self._first_input, self._first_output = self._inputs.start, self._outputs.start

    def _push_inputs(self):
        self.model.set_input_vector(self._real[self._inputs].tolist())

    def _pull_outputs(self):
        self._real[self._outputs] = self.model.output_values()    # one slice of the value array

    def initialize_model(self):
        self.model = TractionModel(self.parameter_values())
        self._push_inputs()
        self.model.initialize(time=0.0)
        self._pull_outputs()

    def step_model(self, current_time, step_size):
        # the inputs and outputs are runs of the value array: read and written in place
        self.model.step_values(step_size, self._real, self._first_input, self._first_output)

    def _fmi2_checked_step(self):
        """For the native FMI wrapper (see :meth:`ArraySlave._fmi2_checked_step`: called once
        the wrapper has made do_step's checks): :meth:`_step_compiled` in place of
        ``_step_checked``."""
        return self._step_compiled if super()._fmi2_checked_step() is not None else None

    def _step_compiled(self, current_time, step_size):
        """``_step_checked`` with the model's compiled step called from here (no Python frame
        between: ~0.3 us less per step); a step it does not take (a new step size, a refused
        ``command``, the brake cylinder in use) goes to ``_step_checked``; a model refusal
        becomes a SlaveError naming the time, as there."""
        try:
            if step_compiled(self._real, self.model.packed, step_size, self._first_input, self._first_output) == 0:
                return True
        except (ValueError, ArithmeticError) as exc:
            raise SlaveError(f"{self.instance_name}: step at t = {current_time:.9g} s: {exc}") from exc
        return self._step_checked(current_time, step_size)
