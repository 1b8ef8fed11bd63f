"""The Python face of our FMU slaves (pythonfmu, FMI 2.0 co-simulation).

A slave declares its variables as :class:`Var` rows; this base registers them with
pythonfmu in order (value reference = row index), keeps every Real value in one numpy
array indexed by value reference (which our native FMI wrapper, ``fmi2_python_cs.c``
beside this module, reads and writes directly for fmi2GetReal/fmi2SetReal, see
:class:`ArraySlave`), refuses NaN/inf inputs naming the input, validates parameters at
initialization through the model's own :class:`ParameterSet`, and turns every model
error into an FMI error with a log message that names the culprit.

No physics here: the subclass owns a model object and maps variables to it.
"""
from __future__ import annotations

import io
import json
import math
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Initial

from .flags import FLAG_INPUT, FLAG_PARAMETER, FLAG_PYTHON_GET, FLAG_REAL, FLAG_SETTABLE

if TYPE_CHECKING:  # only a type here: parameter_vars reads name, unit, ... of any such row
    from ..common.parameters import Parameter

__all__ = ["ArraySlave", "SlaveError", "Var", "parameter_vars", "STATE_FORMAT",
           "FLAG_REAL", "FLAG_SETTABLE", "FLAG_INPUT", "FLAG_PARAMETER", "FLAG_PYTHON_GET"]


@dataclass(frozen=True)
class Var:
    """One FMI scalar variable of a slave.

    ``causality``: "parameter", "input", "output" or "local"; ``kind``: "real",
    "integer" or "string" (string parameters only, e.g. a file name). Outputs are "calculated" (their start is what the FMU reports before the
    first step); parameters and inputs are "exact" with ``start``.
    """

    name: str
    causality: str
    unit: str
    description: str
    start: float = 0.0
    kind: str = "real"
    parameter: Parameter | None = None


def parameter_vars(declarations, defaults: dict | None = None) -> list[Var]:
    """FMI parameter rows for a tuple of :class:`Parameter` (start = default)."""
    defaults = defaults or {}
    return [Var(p.name, "parameter", p.unit, p.full_description,
                float(defaults.get(p.name, p.default)), p.kind, p) for p in declarations]


_CAUSALITY = {
    "parameter": Fmi2Causality.parameter,
    "input": Fmi2Causality.input,
    "output": Fmi2Causality.output,
    "local": Fmi2Causality.local,
}


class SlaveError(ValueError):
    """A refusal inside a slave callback; the FMI wrapper logs its message and returns
    fmi2Error (a ValueError: no traceback is added to the log)."""


_REAL = "real"

#: FMU packages whose kernel compilations are announced on stderr (see _announce_compiles)
_ANNOUNCED: set = set()


def _announce_compiles(module: str) -> None:
    """Once per process and FMU package: say on stderr when numba compiles one of the
    package's kernels, i.e. when its on-disk cache did not have it (a first start, or
    another machine than the build's). numba's ``numba:compile`` event fires only after
    the cache lookup failed, so a run whose kernels load from the cache prints nothing.
    ``module``: the slave class's module, ``<package>.<fmu>.fmu_slave``."""
    import sys

    parts = module.split(".")
    package, label = parts[0], (parts[1] if len(parts) > 2 else parts[0]).replace("_", "-")
    if package in _ANNOUNCED or "numba" not in sys.modules:   # an FMU without kernels:
        return              # numba not imported for it (its import costs 0.3 s)
    _ANNOUNCED.add(package)
    try:
        from numba.core import event
    except ImportError:     # a numba without the event API: nothing to announce
        return
    prefix = package + "."

    class _Announcer(event.Listener):
        said = False

        def on_start(self, ev):
            if self.said:
                return
            func = getattr(ev.data.get("dispatcher"), "py_func", None)
            if getattr(func, "__module__", "").startswith(prefix):
                self.said = True
                sys.stderr.write(f"metro-cosim: compiling the {label} kernels "
                                 f"(first start, cached for later runs)...\n")
                sys.stderr.flush()

        def on_end(self, ev):
            pass

    event.register("numba:compile", _Announcer())


class _RealValues:
    """``slave._values``: item access to the Real value array that returns Python floats
    (an ``np.float64`` would show as ``np.float64(1.5)`` in a message's ``{x!r}``)."""

    __slots__ = ("_a",)

    def __init__(self, array: np.ndarray):
        self._a = array

    def __getitem__(self, i):
        x = self._a[i]
        return float(x) if isinstance(x, np.floating) else x

    def __setitem__(self, i, x) -> None:
        self._a[i] = x

    def __len__(self) -> int:
        return len(self._a)

    def __array__(self, dtype=None, copy=None):
        return self._a if dtype is None else self._a.astype(dtype)


#: version of the payload :meth:`ArraySlave.get_state` returns (the native wrapper adds
#: its own versioned header with the FMU's GUID around it)
STATE_FORMAT = 1

#: attributes that :meth:`ArraySlave.get_state` leaves out: fixed at construction (the
#: variable table and the indexes derived from it, pythonfmu's registrations with their
#: callbacks, the instance's name, resources and log queue) or rebuilt on demand
_STRUCTURAL = frozenset({
    "vars", "variables", "_values", "_kind", "_causality", "_index", "_input_vr", "_param_vr",
    "_real_input_idx", "_real_input_view", "_real_input_zeros", "_param_real_idx", "_vr_index_cache",
    "_output_real_idx", "_setting_real_idx", "author", "copyright", "default_experiment",
    "description", "guid", "instance_name", "license", "log_queue", "modelName", "resources",
    "version", "visible",
})
#: arrays the native wrapper reads by address: restored in place, never rebound
_IN_PLACE = ("_real", "_flags")

#: what a state may contain besides the FMU's own classes (see _StateUnpickler)
_SAFE_GLOBALS = {
    ("builtins", "slice"), ("builtins", "complex"), ("builtins", "set"), ("builtins", "frozenset"),
    ("builtins", "bytearray"), ("builtins", "range"), ("builtins", "object"),
    ("collections", "deque"), ("collections", "OrderedDict"), ("copyreg", "_reconstructor"),
    ("numpy", "ndarray"), ("numpy", "dtype"), ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"), ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"), ("numpy.core.numeric", "_frombuffer"),
    ("numpy._core.numeric", "_frombuffer"), ("uuid", "UUID"),
}


class _StateUnpickler(pickle.Unpickler):
    """Loads a state payload, refusing every global except plain containers, numpy arrays
    and scalars and the classes of the FMU's own packages (``packages``): a crafted state
    cannot call arbitrary functions."""

    def __init__(self, data: bytes, packages: tuple[str, ...]):
        super().__init__(io.BytesIO(data))
        self._packages = packages

    def find_class(self, module, name):
        if (module, name) in _SAFE_GLOBALS:
            return super().find_class(module, name)
        if module.split(".")[0] in self._packages and "." not in name:
            obj = super().find_class(module, name)
            if isinstance(obj, type):
                return obj
        raise pickle.UnpicklingError(f"global '{module}.{name}' is not allowed in an FMU state")


def _as_slice(idx: np.ndarray):
    """``slice(a, b)`` when ``idx`` is a run of consecutive indices a..b-1, else ``idx``."""
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


class ArraySlave(Fmi2Slave):
    """Base slave: flat value storage, input checks, error logging.

    Subclasses set ``variables`` (list of :class:`Var`) before calling
    ``super().__init__`` and implement :meth:`initialize_model` (parameters -> model,
    called on exitInitializationMode) and :meth:`step_model` (one communication step).

    Storage: the values of Real variables live in ``_real``, one numpy float64 array
    indexed by value reference (entries of other variables unused, 0.0; ``_values[vr]``
    reads one of them as a Python float, as before the array existed); Integer and
    String values in the list ``_objects``. ``_flags`` (uint8, one per value reference,
    ``FLAG_*`` bits) says which variables are Real and which fmi2SetReal may store right
    now: Real inputs always, Real parameters until initialization ends, nothing else.
    Both arrays are allocated once and never rebound (only written in place): the native
    FMI wrapper serves fmi2GetReal/fmi2SetReal straight from them (see
    :meth:`_fmi2_real_buffers`) and calls Python only for anything else -- a bad value
    reference, a non-Real variable, a value that is not finite, a variable not settable
    now -- which then gets the checks and messages of :meth:`set_real` / :meth:`get_real`.
    """

    @classmethod
    def declare_variables(cls, defaults: dict | None = None) -> list[Var]:
        """The FMU's variables in value-reference order (``defaults``: baked-in starts)."""
        raise NotImplementedError

    #: ``defaults.json`` beside the subclass's module: parameter defaults baked in at build.
    defaults_file: Path | None = None

    @classmethod
    def build_defaults(cls) -> dict:
        """Parameter defaults baked in at build time (empty when run from the source tree)."""
        path = cls.defaults_file
        return json.loads(path.read_text()) if path is not None and path.is_file() else {}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        _announce_compiles(next((c.__module__ for c in type(self).__mro__
                                 if c.__module__.endswith(".fmu_slave")), type(self).__module__))
        self.variables = type(self).declare_variables(self.build_defaults())
        n = len(self.variables)
        self._kind = [v.kind for v in self.variables]
        self._causality = [v.causality for v in self.variables]
        self._real = np.zeros(n, dtype=np.float64)   # Real values by value reference
        self._values = _RealValues(self._real)          # the same, item access as Python floats
        self._objects: list = [None] * n                # Integer / String values
        self._flags = np.zeros(n, dtype=np.uint8)
        for i, v in enumerate(self.variables):
            if v.kind == _REAL:
                self._real[i] = float(v.start)
                self._flags[i] = FLAG_REAL | (FLAG_SETTABLE if v.causality in ("input", "parameter") else 0)
            else:
                self._objects[i] = v.start
            if v.causality == "input":
                self._flags[i] |= FLAG_INPUT
            elif v.causality == "parameter":
                self._flags[i] |= FLAG_PARAMETER
        self._index = {v.name: i for i, v in enumerate(self.variables)}
        self._input_vr = {i for i, v in enumerate(self.variables) if v.causality == "input"}
        self._param_vr = {i for i, v in enumerate(self.variables) if v.causality == "parameter"}
        # the Real inputs, checked together at every step (see do_step)
        self._real_input_idx = np.array(sorted(i for i in self._input_vr if self._kind[i] == _REAL),
                                        dtype=np.intp)
        self._real_input_zeros = np.zeros(len(self._real_input_idx))
        #: where the Real inputs are one run of value references (the usual case), a view of
        #: them in ``_real`` (never rebound: it stays valid), which do_step's guard reads
        #: without a gather; else None
        sel = _as_slice(self._real_input_idx)
        self._real_input_view = self._real[sel] if isinstance(sel, slice) else None
        self._param_real_idx = np.array(sorted(i for i in self._param_vr if self._kind[i] == _REAL),
                                        dtype=np.intp)
        self._vr_index_cache: dict = {}
        self._output_real_idx = np.array([i for i, v in enumerate(self.variables)
                                          if v.causality == "output" and v.kind == _REAL], dtype=np.intp)
        self._setting_real_idx = np.array([i for i, v in enumerate(self.variables)
                                           if v.causality in ("input", "parameter") and v.kind == _REAL],
                                          dtype=np.intp)
        self._in_init_mode = False
        self._init_inputs = None   # inputs and parameters the model was last initialised with
        self.__initialized = False
        for i, v in enumerate(self.variables):
            self._register(i, v)

    @property
    def _initialized(self) -> bool:
        return self.__initialized

    @_initialized.setter
    def _initialized(self, value) -> None:
        """Initialization ended (or not): Real parameters stop (or start) being settable."""
        self.__initialized = bool(value)
        if self.__initialized:
            self._flags[self._param_real_idx] &= np.uint8(0xFF ^ FLAG_SETTABLE)
        else:
            self._flags[self._param_real_idx] |= np.uint8(FLAG_SETTABLE)

    def _fmi2_real_buffers(self):
        """For the native FMI wrapper: ``(values, flags, values_address, flags_address, n)``.

        ``values``: the float64 Real values by value reference; ``flags``: uint8 ``FLAG_*``
        bits by value reference; both C-contiguous, ``n`` entries, owned by this object and
        never reallocated. The wrapper keeps a reference to the returned tuple while it
        uses the addresses, reads any entry flagged FLAG_REAL and stores a finite value
        into an entry flagged FLAG_REAL | FLAG_SETTABLE without calling Python.
        """
        values, flags = self._real, self._flags
        n = len(self.variables)
        if not (values.dtype == np.float64 and values.flags.c_contiguous and values.shape == (n,)
                and flags.dtype == np.uint8 and flags.flags.c_contiguous and flags.shape == (n,)):
            raise TypeError("ArraySlave buffers have the wrong layout")
        return (values, flags, values.__array_interface__["data"][0], flags.__array_interface__["data"][0], n)

    # -- registration -----------------------------------------------------------------
    def _register(self, i: int, v: Var) -> None:
        causality = _CAUSALITY[v.causality]
        if v.causality == "parameter":
            variability, initial = Fmi2Variability.fixed, Fmi2Initial.exact
        elif v.causality == "input":
            variability, initial = Fmi2Variability.continuous, None
        else:
            variability, initial = Fmi2Variability.continuous, Fmi2Initial.calculated
        if v.kind in ("integer", "string"):
            variability = Fmi2Variability.fixed if v.causality == "parameter" else Fmi2Variability.discrete
        cls = {"integer": Integer, "string": String}.get(v.kind, Real)
        start = None
        if v.causality in ("parameter", "input"):
            start = {"integer": int, "string": str}.get(v.kind, float)(v.start)
        var = cls(v.name, start=start, causality=causality, variability=variability,
                  initial=initial, description=v.description,
                  getter=(lambda i=i: self._get(i)),
                  setter=(lambda x, i=i: self._store(i, x)))
        self.register_variable(var, nested=False)

    # -- value access (batched) -------------------------------------------------------
    def _get(self, i: int):
        if self._kind[i] == _REAL:
            return float(self._real[i])
        return self._objects[i]

    def _store(self, i: int, x) -> None:
        kind = self._kind[i]
        if kind == "string":
            if self._initialized:
                self._fail(f"parameter '{self.variables[i].name}' cannot be changed after initialization")
            self._objects[i] = str(x)
            return
        causality = self._causality[i]
        if causality == "input" or causality == "parameter":
            xf = float(x)
            if not math.isfinite(xf):
                v = self.variables[i]
                self._fail(f"{v.causality} '{v.name}' = {x!r} is not finite (NaN or infinite); refused")
            if causality == "parameter" and self._initialized:
                self._fail(f"parameter '{self.variables[i].name}' cannot be changed after initialization")
        else:
            self._fail(f"{causality} '{self.variables[i].name}' cannot be set (it is calculated by the FMU)")
        if kind == _REAL:
            self._real[i] = x
        else:
            self._objects[i] = x

    def set_real(self, vrs, values):
        for vr, x in zip(vrs, values):
            self._store(vr, x)

    def set_integer(self, vrs, values):
        for vr, x in zip(vrs, values):
            self._store(vr, int(x))

    def set_string(self, vrs, values):
        for vr, x in zip(vrs, values):
            self._store(vr, x)

    def get_string(self, vrs):
        get = self._get
        return [str(get(vr)) for vr in vrs]

    def get_real(self, vrs):
        if self._in_init_mode:
            self._outputs_for_current_inputs()
        get = self._get
        return [float(get(vr)) for vr in vrs]

    def get_integer(self, vrs):
        get = self._get
        return [int(get(vr)) for vr in vrs]

    def value(self, name: str):
        return self._get(self._index[name])

    def _vr_index(self, vrs):
        """``vrs`` as an intp index array, cached for a list used again (model-side access
        passes the same lists every step); the cached copy is compared, so a list changed
        in place is noticed."""
        if type(vrs) is not list:
            return np.asarray(vrs, dtype=np.intp)
        hit = self._vr_index_cache.get(id(vrs))
        if hit is not None and hit[0] == vrs:
            return hit[1]
        idx = np.asarray(vrs, dtype=np.intp)
        if len(self._vr_index_cache) >= 64:
            self._vr_index_cache.clear()
        self._vr_index_cache[id(vrs)] = (list(vrs), idx)
        return idx

    def read(self, vrs) -> np.ndarray:
        """Values of the Real variables at the given value references, as a new float64
        array (model-side access, no checks)."""
        return self._real[self._vr_index(vrs)]

    def write(self, vrs, values) -> None:
        """Store model results (Real outputs) at the given value references."""
        idx = self._vr_index(vrs)
        if not hasattr(values, "__len__"):
            values = list(values)
        if len(values) == len(idx):
            self._real[idx] = values
        else:  # as zip: up to the shorter of the two
            vals = self._real
            for vr, x in zip(vrs, values):
                vals[vr] = float(x)

    def parameter_values(self) -> dict:
        get = self._get
        return {v.name: get(i) for i, v in enumerate(self.variables) if v.causality == "parameter"}

    # -- error reporting --------------------------------------------------------------
    def _fail(self, message: str):
        raise SlaveError(f"{self.instance_name}: {message}")

    def _guard(self, what: str, fn, *args):
        """Run a model call; a model refusal (ValueError, ArithmeticError) becomes a
        SlaveError saying what was being done. Anything else propagates: the wrapper logs
        it with its traceback."""
        try:
            return fn(*args)
        except SlaveError:
            raise
        except (ValueError, ArithmeticError) as exc:  # model refusals carry their own message
            raise SlaveError(f"{self.instance_name}: {what}: {exc}") from exc

    # -- FMI callbacks ----------------------------------------------------------------
    def _settings(self):
        """What the model's initialization depends on: the Real inputs and parameters and
        the Integer/String values."""
        return self._real[self._setting_real_idx].tobytes(), tuple(self._objects)

    def _outputs_for_current_inputs(self) -> None:
        """Initialization mode: outputs are those of the model initialised with the current
        inputs and parameters (FMI 2.0: masters such as libcosim and ecos read outputs and
        pass them on before fmi2ExitInitializationMode). Re-initialised only if a setting
        changed since the last time."""
        now = self._settings()
        if now != self._init_inputs:
            self._guard("initialization", self.initialize_model)
            self._init_inputs = now

    def enter_initialization_mode(self):
        self._in_init_mode = True
        self._init_inputs = None
        # the native wrapper's fast fmi2GetReal must not return outputs not computed yet
        self._flags[self._output_real_idx] |= np.uint8(FLAG_PYTHON_GET)

    def exit_initialization_mode(self):
        if self._in_init_mode:
            self._outputs_for_current_inputs()
        else:   # a host that skips fmi2EnterInitializationMode
            self._guard("initialization", self.initialize_model)
        self._in_init_mode = False
        self._flags[self._output_real_idx] &= np.uint8(0xFF ^ FLAG_PYTHON_GET)
        self._initialized = True

    def do_step(self, current_time: float, step_size: float) -> bool:
        if not (step_size > 0.0 and math.isfinite(step_size)):
            self._fail(f"communication step size {step_size!r} must be a positive finite number")
        # Every set path refuses a non-finite input already; this guard costs one dot
        # product: 0 * x is NaN exactly when x is NaN or infinite.
        view = self._real_input_view
        if view is None:
            view = self._real[self._real_input_idx]
        if len(view) and not math.isfinite(view.dot(self._real_input_zeros)):
            for i in self._real_input_idx:
                x = float(self._real[i])
                if not math.isfinite(x):
                    self._fail(f"input '{self.variables[i].name}' = {x!r} is not finite; refused")
        return self._step_checked(current_time, step_size)

    def _step_checked(self, current_time: float, step_size: float) -> bool:
        """:meth:`do_step` once its checks have passed: the model's step, a model refusal
        (ValueError, ArithmeticError) turned into a SlaveError naming the time."""
        try:  # as _guard, without formatting the message at every step
            self.step_model(current_time, step_size)
        except SlaveError:
            raise
        except (ValueError, ArithmeticError) as exc:  # model refusals carry their own message
            raise SlaveError(f"{self.instance_name}: step at t = {current_time:.9g} s: {exc}") from exc
        return True

    def _fmi2_checked_step(self):
        """For the native FMI wrapper: what it may call as ``f(current_time, step_size)``
        for fmi2DoStep once it has itself checked what :meth:`do_step` checks -- the step
        size positive and finite, every Real input finite (the entries flagged
        ``FLAG_REAL | FLAG_INPUT`` of the value array) -- or ``None`` when a subclass
        overrides :meth:`do_step` (the wrapper then calls ``do_step``). The checks in C cost
        a few nanoseconds against ~0.8 us in Python (measured: the vehicle's 36 inputs)."""
        return self._step_checked if type(self).do_step is ArraySlave.do_step else None

    # -- FMU state (fmi2GetFMUstate / fmi2SetFMUstate, serialization) ----------------
    def get_state(self) -> bytes:
        """The slave's complete state as bytes: the Real value array and the flag array,
        the Integer/String values, the mode flags and every attribute a subclass set (the
        model object with all its arrays, integrator history, caches and held inputs),
        pickled together (shared references kept). The native wrapper wraps it in a
        header with the FMU's GUID, the format version and a checksum."""
        attrs = {k: v for k, v in self.__dict__.items() if k not in _STRUCTURAL}
        payload = {"format": STATE_FORMAT, "class": type(self).__qualname__,
                   "n": len(self.variables), "attrs": attrs}
        try:
            return pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # an attribute that cannot be saved: name it
            for k, v in attrs.items():
                try:
                    pickle.dumps(v, protocol=pickle.HIGHEST_PROTOCOL)
                except Exception:
                    self._fail(f"the FMU state cannot hold attribute '{k}' ({type(v).__name__}): {exc}")
            raise

    def set_state(self, data) -> None:
        """Restore a state of :meth:`get_state` (of this FMU: same class and variable
        table); anything else is refused with a message and the slave is left as it was."""
        packages = tuple({type(self).__module__.split(".")[0], __name__.split(".")[0]}
                         | {c.__module__.split(".")[0] for c in type(self).__mro__})
        try:
            payload = _StateUnpickler(bytes(data), packages).load()
        except Exception as exc:
            self._fail(f"the FMU state cannot be read ({type(exc).__name__}: {exc}); state not restored")
        if not isinstance(payload, dict) or payload.get("format") != STATE_FORMAT:
            got = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
            self._fail(f"the FMU state has format {got!r}, this FMU reads format {STATE_FORMAT}; state not restored")
        if payload.get("class") != type(self).__qualname__ or payload.get("n") != len(self.variables):
            self._fail(f"the FMU state is of {payload.get('class')!r} with {payload.get('n')!r} variables, "
                       f"not of {type(self).__qualname__!r} with {len(self.variables)}; state not restored")
        attrs = payload["attrs"]
        for k in _IN_PLACE:
            a = attrs.get(k)
            mine = getattr(self, k)
            if not isinstance(a, np.ndarray) or a.shape != mine.shape or a.dtype != mine.dtype:
                self._fail(f"the FMU state's '{k}' does not match this FMU; state not restored")
        for k, v in attrs.items():
            if k in _IN_PLACE:
                getattr(self, k)[:] = v
            else:
                setattr(self, k, v)

    # -- to implement -----------------------------------------------------------------
    def initialize_model(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def step_model(self, current_time: float, step_size: float) -> None:  # pragma: no cover
        raise NotImplementedError
