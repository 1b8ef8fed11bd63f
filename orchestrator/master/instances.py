"""The instance layer: one FMU instance behind a small interface, in this process or another.

Every instance, local (:class:`LocalInstance`, FMPy's ``FMU2Slave`` in this process) or
out of process (:class:`orchestrator.master.remote.RemoteInstance`, a proxy for one in a
worker process), has:

- ``name`` (the component), ``instance_name`` (what the FMU is instantiated as: the
  component's name, or ``<name>_probeN`` for an initialization probe), ``vars``
  ({name: FMPy ScalarVariable}), ``state`` (loaded, instantiated, initializing,
  initialized, failed, freed), ``remote``;
- ``out_names`` / ``out_index`` / ``n_out`` / ``out``: its Real outputs and their values
  (a float64 array; :func:`bind_outputs` moves every instance's into one contiguous
  array, which the algorithms read inputs from and the results are recorded from);
- ``in_names`` / ``n_in`` / ``inp``: the inputs the master sets at each step, in the order
  :meth:`prepare_inputs` gave, with their values;
- the FMI calls ``instantiate``, ``setup_experiment``, ``enter_initialization_mode``,
  ``set_values``, ``exit_initialization_mode``, ``push_inputs`` (fmi2SetReal of ``inp``),
  ``do_step``, ``pull_outputs`` (fmi2GetReal into ``out``), ``free``;
- :meth:`port`: the three calls of a macro step prepared once (:class:`Port`), which is
  all the algorithms use.

A failing call raises; :class:`orchestrator.master.execution.Execution` turns that into a
:class:`~orchestrator.errors.SimulationError` naming the instance, the FMI function, the
time and the message the FMU logged.
"""
from __future__ import annotations

import ctypes
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import SystemDefinitionError

__all__ = ["LocalInstance", "Port", "bind_outputs", "load_model_descriptions"]


def load_model_descriptions(system) -> dict:
    """{component: FMPy ModelDescription}; a missing or unreadable FMU is refused by name."""
    from fmpy import read_model_description

    out = {}
    for c in system.components:
        src = Path(c.source)
        if not src.is_file():
            raise SystemDefinitionError(f"component '{c.name}': FMU '{src}' not found")
        try:
            md = read_model_description(str(src), validate=False)
        except Exception as exc:
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise SystemDefinitionError(f"component '{c.name}': '{src.name}' is not a readable FMU: {first}") from None
        if md.fmiVersion != "2.0":
            raise SystemDefinitionError(f"component '{c.name}': '{src.name}' is FMI {md.fmiVersion}; "
                                        "only FMI 2.0 is supported")
        if md.coSimulation is None:
            raise SystemDefinitionError(f"component '{c.name}': '{src.name}' has no co-simulation interface")
        out[c.name] = md
    return out


def real_outputs(md) -> list[str]:
    """The names of a model description's Real outputs, in declaration order."""
    return [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real"]


@dataclass
class Port:
    """One instance's macro step, prepared once: ``push()``, ``step()``, ``pull()`` each
    return the FMI status (0 ok, 1 warning; above that the step failed).

    ``inp`` is where the algorithm puts the inputs before ``push()``; ``source`` the
    positions in the output array they are taken from, in the same order (``-1``: an input
    a manipulator sets). ``reads_outputs``: ``inp`` is a view of the output array itself
    (no copy needed: the inputs form one contiguous run of it, in order). ``step()`` reads
    the communication point and step size from the plan's clock (two ctypes doubles
    shared by every port).
    """

    instance: object
    inp: np.ndarray
    source: np.ndarray
    reads_outputs: bool
    push: Callable[[], int]
    step: Callable[[], int]
    pull: Callable[[], int]


class LocalInstance:
    """One FMU instance in this process (FMPy ``FMU2Slave``) with its value references and
    buffers prepared once."""

    remote = False

    def __init__(self, name: str, md, unzip_dir: str, fmu_log, instance_name: str | None = None,
                 fmi_call_logger=None):
        from fmpy.fmi2 import FMU2Slave

        self.name = name
        self.instance_name = instance_name or name
        self.md = md
        self.vars = {v.name: v for v in md.modelVariables}
        self.fmu_log = fmu_log
        self.call_logged = fmi_call_logger is not None
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip_dir,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=self.instance_name,
                             fmiCallLogger=(None if fmi_call_logger is None else
                                            (lambda msg, n=self.instance_name: fmi_call_logger(n, msg))))
        self.state = "loaded"
        self.out_names = real_outputs(md)
        self.out_index = {n: i for i, n in enumerate(self.out_names)}
        n = len(self.out_names)
        self.n_out = n
        self._out_vrs = (ctypes.c_uint * max(n, 1))(*[self.vars[x].valueReference for x in self.out_names])
        self._out_buf = (ctypes.c_double * max(n, 1))()
        self.out = np.ctypeslib.as_array(self._out_buf)[:n]
        self.prepare_inputs([], [])

    # -- FMI calls ------------------------------------------------------------------------
    def instantiate(self, callbacks) -> None:
        try:
            self.fmu.instantiate(visible=False, callbacks=callbacks, loggingOn=True)
        finally:
            pythonfmu_keepalive(self.fmu.unzipDirectory)
        self.state = "instantiated"

    def setup_experiment(self, start_time: float, stop_time: float) -> None:
        self.fmu.setupExperiment(None, start_time, stop_time)

    def enter_initialization_mode(self) -> None:
        self.fmu.enterInitializationMode()
        self.state = "initializing"

    def exit_initialization_mode(self) -> None:
        self.fmu.exitInitializationMode()
        self.state = "initialized"

    def set_values(self, values: dict) -> None:
        """Set parameters, start values or inputs by name, one call per type."""
        groups: dict[str, tuple[list, list]] = {}
        for name, value in values.items():
            v = self.vars[name]
            vrs, vals = groups.setdefault(v.type, ([], []))
            vrs.append(v.valueReference)
            vals.append(value)
        for typ, (vrs, vals) in groups.items():
            if typ == "Real":
                self.fmu.setReal(vrs, [float(x) for x in vals])
            elif typ in ("Integer", "Enumeration"):
                self.fmu.setInteger(vrs, [int(float(x)) for x in vals])
            elif typ == "Boolean":
                self.fmu.setBoolean(vrs, [str(x).lower() in ("1", "true", "1.0") for x in vals])
            elif typ == "String":
                self.fmu.setString(vrs, [str(x) for x in vals])

    def prepare_inputs(self, names: list[str], starts: list[float]) -> None:
        """The inputs set at every step (``inp``, in this order) and their first values."""
        self.in_names = list(names)
        n = len(names)
        self._in_vrs = (ctypes.c_uint * max(n, 1))(*[self.vars[x].valueReference for x in names])
        self._in_buf = (ctypes.c_double * max(n, 1))(*starts)
        self.inp = np.ctypeslib.as_array(self._in_buf)[:n]
        self.n_in = n

    def push_inputs(self) -> None:
        if self.n_in:
            self.fmu.fmi2SetReal(self.fmu.component, self._in_vrs, self.n_in, self._in_buf)

    def pull_outputs(self) -> None:
        if self.n_out:
            self.fmu.fmi2GetReal(self.fmu.component, self._out_vrs, self.n_out, self._out_buf)

    def do_step(self, t: float, h: float) -> None:
        self.fmu.fmi2DoStep(self.fmu.component, t, h, 1)

    def output(self, name: str) -> float:
        return float(self.out[self.out_index[name]])

    def serialize_state(self) -> bytes:
        """The FMU's state now, serialized (fmi2GetFMUstate, fmi2SerializeFMUstate)."""
        fmu = self.fmu
        state = fmu.getFMUstate()
        try:
            return bytes(fmu.serializeFMUstate(state))
        finally:
            fmu.freeFMUstate(state)

    def restore_state(self, data: bytes) -> None:
        """Put a state of :meth:`serialize_state` back (fmi2DeSerializeFMUstate, fmi2SetFMUstate)."""
        fmu = self.fmu
        state = fmu.deSerializeFMUstate(bytes(data))
        try:
            fmu.setFMUstate(state)
        finally:
            fmu.freeFMUstate(state)

    def free(self) -> None:
        if self.state in ("failed", "freed", "loaded"):
            return
        try:
            if self.state in ("initialized", "initializing"):
                self.fmu.terminate()
        except Exception:
            pass
        try:
            # fmi2FreeInstance only: FMPy's freeInstance() also unloads the shared library,
            # which other instances of the same FMU in this process still use (seen: a
            # pythonfmu FMU crashed the process at the next garbage collection).
            self.fmu.fmi2FreeInstance(self.fmu.component)
        except Exception:
            pass
        self.state = "freed"

    # -- the macro step -------------------------------------------------------------------
    def bind_output_buffer(self, glob, offset: int) -> None:
        """Move the outputs into ``glob`` (a ctypes double array) at ``offset``."""
        n = self.n_out
        if n:
            buf = (ctypes.c_double * n).from_buffer(glob, 8 * offset)
            ctypes.memmove(buf, self._out_buf, 8 * n)
            self._out_buf = buf
            self.out = np.ctypeslib.as_array(buf)

    def port(self, source: np.ndarray, glob, clock_t, clock_h, *, share: bool = True) -> Port:
        """The macro step's three calls, prepared once. ``source``: the positions in
        ``glob`` the inputs are taken from (:meth:`prepare_inputs` ordered them by it; -1:
        set by a manipulator). With ``share``, where they form one contiguous run of
        ``glob``, fmi2SetReal reads them from ``glob`` itself (no copy). The FMI functions
        are ctypes function objects of the FMU's library with prepared ctypes arguments
        (FMPy's own wrappers when an FMI call logger is on, so that every call is logged)."""
        src = np.asarray(source, dtype=np.intp)
        n_in = self.n_in
        shared = share and n_in > 0 and src[0] >= 0 and np.array_equal(src, np.arange(src[0], src[0] + n_in))
        if shared:
            self._in_buf = (ctypes.c_double * n_in).from_buffer(glob, 8 * int(src[0]))
            self.inp = np.ctypeslib.as_array(self._in_buf)
        c = ctypes.c_void_p(self.fmu.component)
        if self.call_logged:
            set_f, step_f, get_f = (_status_of(getattr(self.fmu, f)) for f in
                                    ("fmi2SetReal", "fmi2DoStep", "fmi2GetReal"))
        else:
            dll = _python_api_view(self.fmu.dll)
            # fresh function objects without argtypes: the arguments are ctypes objects already
            set_f, step_f, get_f = dll["fmi2SetReal"], dll["fmi2DoStep"], dll["fmi2GetReal"]
            for f in (set_f, step_f, get_f):
                f.restype = ctypes.c_int
        set_args = (c, self._in_vrs, ctypes.c_size_t(n_in), self._in_buf)
        step_args = (c, clock_t, clock_h, ctypes.c_int(1))        # noSetFMUStatePriorToCurrentPoint
        get_args = (c, self._out_vrs, ctypes.c_size_t(self.n_out), self._out_buf)
        return Port(self, self.inp, src, shared,
                    push=(lambda: set_f(*set_args)) if n_in else _ok,
                    step=lambda: step_f(*step_args),
                    pull=(lambda: get_f(*get_args)) if self.n_out else _ok)


def _ok() -> int:
    return 0


def _python_api_view(dll):
    """``dll`` as ctypes calls it with the GIL held (``ctypes.PyDLL``) when it is an FMU
    library of the project's FMI wrapper (``fmus/runtime/fmi2_python_cs.c``: it exports
    ``fmi2pyRuntimeVersion``), which takes the GIL itself in every call that runs Python
    and starts no thread: so the release before each call and the re-acquisition inside
    it are saved (~0.1 us per fmi2DoStep, ~0.05 us per fmi2SetReal / fmi2GetReal, measured
    on the default FMUs). Any other library (a C FMU, pythonfmu's own binary, whose worker
    thread needs the GIL) is called as FMPy loaded it, the GIL released."""
    try:
        getattr(dll, "fmi2pyRuntimeVersion")
    except AttributeError:
        return dll
    return ctypes.PyDLL(dll._name, handle=dll._handle)


def _status_of(fmpy_function):
    """An FMPy-wrapped FMI function (raises on status > warning) as one returning the status."""
    from fmpy.fmi1 import FMICallException

    def call(*args) -> int:
        try:
            fmpy_function(*args)
        except FMICallException as exc:
            return int(exc.status)
        return 0
    return call


def bind_outputs(instances) -> tuple[object, np.ndarray, dict]:
    """Move the outputs of ``instances`` (in order) into one contiguous float64 array.

    Returns ``(glob, values, offsets)``: the ctypes array, a numpy view of it and
    {instance name: offset of its first output}. Each instance's ``out`` becomes a view of it.
    """
    total = sum(i.n_out for i in instances)
    glob = (ctypes.c_double * max(total, 1))()
    offsets = {}
    off = 0
    for inst in instances:
        offsets[inst.name] = off
        inst.bind_output_buffer(glob, off)
        off += inst.n_out
    return glob, np.ctypeslib.as_array(glob)[:total], offsets


#: References to the module dictionaries of pythonfmu slave scripts (see below).
_PYTHONFMU_DICT_REFS: list = []


def pythonfmu_keepalive(unzip_dir) -> None:
    """Work around pythonfmu 0.7's reference-count bug, for FMUs that carry pythonfmu's own
    prebuilt binary (third-party ones; ours ship the project's wrapper): each
    fmi2Instantiate of such an FMU releases one reference to its slave module's
    ``__dict__`` that it never took (``Py_DECREF`` of the borrowed ``PyModule_GetDict``
    result). After a few instantiations in one process the dict is freed: the next
    instantiation fails with "module has no attribute ..." or the process crashes at a
    garbage collection. Holding one reference per instantiation keeps the count right."""
    marker = Path(unzip_dir) / "resources" / "slavemodule.txt"
    try:
        name = marker.read_text().splitlines()[0].strip()
    except (OSError, IndexError):
        return
    mod = sys.modules.get(name)
    if mod is not None:
        d = mod.__dict__
        # +1 for this instantiation; a reserve of 100 the first time the module is seen,
        # for instantiations by other code in this process (e.g. fmpy.simulate_fmu)
        first = not any(x is d for x in _PYTHONFMU_DICT_REFS)
        _PYTHONFMU_DICT_REFS.extend([d] * (101 if first else 1))
