"""The co-simulation master: FMPy-loaded FMI 2.0 co-simulation FMUs at a fixed macro step.

Public API (docs/orchestrator.md)::

    from orchestrator.master import run_system, default_system, load_system
    system = default_system("build/fmus", rigid_rail=True)
    result = run_system(system, "out/run1", stop_time=1.0, macro_step=1e-4)
    result.summary["final_speed_m_s"], result.csv_path, result.mat_path

Algorithms (``system.algorithm``):

- ``jacobi``: every instance takes its inputs from the outputs at t_n, then all step;
- ``gauss-seidel``: the instances step one after another in the component order, each
  taking the outputs of those already stepped (at t_n+1) and the others' at t_n.

Input extrapolation (``system.extrapolation``): order 0 holds the last output over the
step; order 1 predicts it one macro step ahead, u = y_n + (y_n - y_n-1) h_n / h_n-1,
which is what a one-step lag needs (the track's inputs are the wheel positions at the
end of the step and the force averaged over it). It applies to inputs taken from an
instance that has not stepped yet and to connections with ``extrapolate=True``; the
rail motion the track sends describes the start of the step and is never extrapolated.

Initialization (FMI 2.0: instantiate, set values, enter initialization mode; then per
instance in ``system.init_order()``: set inputs, exit initialization mode, get outputs):
an :class:`~orchestrator.system.InitBinding` source is first initialised alone in a probe
instance on its own start values (the vehicle on the rigid rail: its static wheel loads
and wheel positions); its outputs preload the target (the track's ``wheelK.static_load``
parameters and ``wheelK.x`` inputs) before the target leaves initialization mode; the
vehicle then gets the track's initial rail deflection, irregularity and local rail model
as inputs before it leaves initialization mode and settles into its static equilibrium on
the preloaded track, so the run starts without a drop transient.

Each macro step makes one ``fmi2SetReal``, one ``fmi2DoStep`` and one ``fmi2GetReal``
call per instance (value references and buffers prepared once). An FMU failing (status
error or fatal) stops the run with :class:`~orchestrator.errors.SimulationError` carrying
the message the FMU logged; the results recorded so far stay on disk, flushed.

Out of process (``out_of_process=`` / ``Component.out_of_process``, :mod:`orchestrator.worker`):
an instance runs in its own worker process behind a proxy with the same interface; a
macro step is one message "set inputs, doStep, get outputs" and one reply; with Jacobi
the workers step concurrently. Same results, same errors; a worker that dies is reported
by instance name with its exit code or signal.
"""
from __future__ import annotations

import ctypes
import fnmatch
import inspect
import json
import math
import os
import shutil
import sys
import time as _time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import CosimError, SimulationError, SystemDefinitionError
from .recording import ResultRecorder, WriterProcess
from .system import (Component, Connection, InitBinding, System, check_settings,  # noqa: F401
                     check_system, default_system)

__all__ = ["Master", "RunResult", "run_system", "default_system", "load_system", "SimulationError",
           "SystemDefinitionError", "select_out_of_process"]

_STATUS = ["ok", "warning", "discard", "error", "fatal", "pending"]


def load_system(path: str | Path) -> System:
    """A system from an SSP file."""
    from .ssp import read_ssp

    return read_ssp(path)


def load_model_descriptions(system: System) -> dict:
    """{component: fmpy ModelDescription}; a missing or unreadable FMU is refused by name."""
    from fmpy import read_model_description

    out = {}
    for c in system.components:
        src = Path(c.source)
        if not src.is_file():
            raise SystemDefinitionError(f"component '{c.name}': FMU '{src}' not found")
        try:
            md = read_model_description(str(src), validate=False)
        except Exception as exc:
            raise SystemDefinitionError(f"component '{c.name}': '{src.name}' is not a readable FMU: "
                                        f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
        if md.fmiVersion != "2.0":
            raise SystemDefinitionError(f"component '{c.name}': '{src.name}' is FMI {md.fmiVersion}; "
                                        "only FMI 2.0 is supported")
        if md.coSimulation is None:
            raise SystemDefinitionError(f"component '{c.name}': '{src.name}' has no co-simulation interface")
        out[c.name] = md
    return out


# ----------------------------------------------------------------------------------------
class _Logbook:
    """FMU log messages by instance, through one logger callback shared by all instances."""

    def __init__(self, echo=None):
        from fmpy import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

        self.messages: dict[str, list[tuple[int, str, str]]] = {}
        self.echo = echo
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(self._log)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy

            addLoggerProxy(ctypes.byref(self.callbacks))   # formats printf-style messages
        except Exception:  # pragma: no cover - FMPy without its logging helper
            pass

    def _log(self, env, instance, status, category, message):
        name = instance.decode("utf-8", "replace") if instance else "?"
        text = message.decode("utf-8", "replace") if message else ""
        cat = category.decode("utf-8", "replace") if category else ""
        self.add(name, int(status), cat, text)

    def add(self, name: str, status: int, category: str, text: str) -> None:
        """Record one message (the logger callback's, or one forwarded by a worker process)."""
        self.messages.setdefault(name, []).append((int(status), category, text))
        if self.echo is not None and status >= 1:
            self.echo(f"[{_STATUS[status] if 0 <= status < 6 else status}] {name}: {text}")

    def failure_message(self, instance: str) -> str:
        """The FMU's own account of its failure (first error/fatal message it logged,
        preferring a model message over the wrapper's generic 'Fatal py exception')."""
        msgs = [m for m in self.messages.get(instance, []) if m[0] >= 3]
        if not msgs:
            return ""
        generic = "Fatal py exception encountered"
        specific = [m for m in msgs if not m[2].startswith(generic)]
        text = (specific or msgs)[0][2].strip()
        if text.startswith(generic):  # pythonfmu's wrapper: the exception follows the first line
            rest = [ln.strip() for ln in text.splitlines()[1:] if ln.strip()]
            text = " ".join(rest) if rest and rest != ["unknown error"] else text
        prefix = f"{instance}: "
        text = text[len(prefix):] if text.startswith(prefix) else text
        lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
        # our slaves append a traceback after the message: keep the message
        if len(lines) > 1 and lines[1].startswith("Traceback"):
            lines = lines[:1]
        return " | ".join(lines)

    def all_lines(self) -> list[str]:
        out = []
        for inst, msgs in self.messages.items():
            for status, cat, text in msgs:
                label = _STATUS[status] if 0 <= status < 6 else str(status)
                out.append(f"[{label}] {inst}: {text}")
        return out


class _Instance:
    """One FMU instance with its prepared value references and buffers (in this process;
    :class:`orchestrator.worker.RemoteInstance` has the same interface for an instance in a
    worker process)."""

    remote = False

    def __init__(self, comp: Component, md, unzip_dir: str, logbook: _Logbook, instance_name: str | None = None,
                 fmi_call_logger=None):
        from fmpy.fmi2 import FMU2Slave

        self.name = comp.name
        self.instance_name = instance_name or comp.name
        self.comp = comp
        self.md = md
        self.vars = {v.name: v for v in md.modelVariables}
        self.logbook = logbook
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip_dir,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=self.instance_name,
                             fmiCallLogger=(None if fmi_call_logger is None else
                                            (lambda msg, n=self.instance_name: fmi_call_logger(n, msg))))
        self.state = "loaded"
        self.out_names = [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
        self.out_index = {n: i for i, n in enumerate(self.out_names)}
        n = len(self.out_names)
        self._out_vrs = (ctypes.c_uint * max(n, 1))(*[self.vars[x].valueReference for x in self.out_names])
        self._out_buf = (ctypes.c_double * max(n, 1))()
        self.out = np.ctypeslib.as_array(self._out_buf)[:n]
        self.prev = np.zeros(n)
        self.n_out = n
        # connected / driven inputs: prepared by the master
        self.in_names: list[str] = []
        self.links: list = []
        self.driven: list = []

    # -- FMI calls ------------------------------------------------------------------------
    def instantiate(self, callbacks) -> None:
        try:
            self.fmu.instantiate(visible=False, callbacks=callbacks, loggingOn=True)
        finally:
            _pythonfmu_keepalive(self.fmu.unzipDirectory)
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
        """Set parameters/start values by name, batched per type."""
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


#: References to the module dictionaries of pythonfmu slave scripts (see below).
_PYTHONFMU_DICT_REFS: list = []


def _pythonfmu_keepalive(unzip_dir) -> None:
    """Work around pythonfmu 0.7.0's refcount bug (FMUs with pythonfmu's own prebuilt binary:
    third-party ones, the failing test FMU; ours ship the project's binary, see
    orchestrator/build.py): each fmi2Instantiate of such an FMU
    releases one reference to its slave module's ``__dict__`` that it never took
    (``Py_DECREF`` of the borrowed ``PyModule_GetDict`` result in ``findClass``). After a
    few instantiations in one process the dict is freed: the next instantiation fails with
    "module has no attribute ..." or the process crashes at a garbage collection. Holding
    one reference per instantiation keeps the count right. No effect on other FMUs."""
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


@dataclass
class RunResult:
    """What :func:`run_system` returns."""

    out_dir: Path
    csv_path: Path | None
    mat_path: Path | None
    summary: dict
    report_dir: Path | None = None
    columns: list[str] = field(default_factory=list)

    def read(self, columns=None) -> dict:
        """The recorded results as {column: array} (from the MAT file when written)."""
        from .recording import read_csv, read_mat

        if self.mat_path is not None and self.mat_path.is_file():
            keep = ["time"] + list(columns or self.columns)
            data = read_mat(self.mat_path, columns=keep)   # streamed: only these columns
            return {k: data[k] for k in keep}
        return read_csv(self.csv_path, columns)


class Master:
    """Runs a :class:`System`. Use :func:`run_system` unless you need the steps yourself:

    ``m = Master(system); m.initialize(); while m.time < m.stop_time: m.step(); m.close()``.
    ``fmi_call_logger(instance, message)``: receives every FMI call (FMPy's call logger).

    ``record``: glob patterns over ``instance.variable`` of the outputs to record (default
    all outputs). ``inputs``: values or functions ``f(t)`` / ``f(t, outputs)`` for inputs
    no connection drives, by ``instance.variable``.

    ``out_of_process``: which instances run in their own worker process
    (:mod:`orchestrator.worker`): ``None`` (default) the components' ``out_of_process``
    flags; ``"all"`` or ``True`` every instance; ``False`` none; or instance names (a set,
    a list, or a string ``"vehicle,track"``). The results are the same either way.

    ``timing``: accumulate the wall time of every instance's ``fmi2SetReal``,
    ``fmi2DoStep``, ``fmi2GetReal`` (an out-of-process instance: its exchange, as the
    master waits for it), its initialization calls, the recording and the master's own
    work; :meth:`run` puts it in ``summary["timing"]`` (:meth:`timing_summary`). Off by
    default (``METRO_COSIM_TIMING=1`` turns it on): then nothing is timed.
    """

    def __init__(self, system: System, *, record=None, inputs: dict | None = None, echo_log=None,
                 fmi_call_logger=None, out_of_process=None, timing: bool | None = None):
        self.system = system
        self.fmi_call_logger = fmi_call_logger
        #: wall-time accumulation per instance and FMI function (``summary["timing"]``);
        #: ``None``: the environment variable ``METRO_COSIM_TIMING`` (1 = on)
        if timing is None:
            timing = os.environ.get("METRO_COSIM_TIMING", "").strip().lower() in ("1", "true", "yes", "on")
        self.timing = bool(timing)
        self._timing: dict[str, dict[str, float]] = {}
        self._in_init = False
        #: how the last run() stepped: "fast" (the specialised loop) or "generic"
        self.loop = None
        check_settings(system)
        self.out_of_process = select_out_of_process(system, out_of_process)
        self.mds = load_model_descriptions(system)
        check_system(system, self.mds)
        self.inputs = dict(inputs or {})
        self._check_inputs()
        self.record_patterns = list(record) if record else None
        self.logbook = _Logbook(echo_log)
        self.instances: dict[str, _Instance] = {}
        self._unzip: dict[str, str] = {}
        self.time = float(system.start_time)
        self.stop_time = float(system.stop_time)
        self.start_time = float(system.start_time)
        self._steps_done = 0
        self._have_prev = False
        self._h_prev = None
        self._current = None
        self._probes: list[_Instance] = []
        self.init_info: dict = {}
        self.columns = self._columns()
        self._stepping = None                # a step between step_begin() and step_end()
        self._workers: dict = {}             # component name -> orchestrator.worker.WorkerProcess
        self._worker_dir: str | None = None  # the workers' output files
        #: what the workers wrote on stdout/stderr, by component (filled at close)
        self.worker_output: dict[str, str] = {}

    # -- preparation ----------------------------------------------------------------------
    def _check_inputs(self) -> None:
        driven = {(c.end_element, c.end_connector) for c in self.system.connections}
        for key in self.inputs:
            inst, _, var = key.partition(".")
            if inst not in self.mds:
                raise SystemDefinitionError(f"input '{key}': unknown component '{inst}'")
            v = next((x for x in self.mds[inst].modelVariables if x.name == var), None)
            if v is None:
                raise SystemDefinitionError(f"input '{key}': component '{inst}' has no variable '{var}'")
            if v.causality != "input" or v.type != "Real":
                raise SystemDefinitionError(f"input '{key}': is a {v.causality} {v.type} variable, "
                                            "not a Real input")
            if (inst, var) in driven:
                raise SystemDefinitionError(f"input '{key}': already driven by a connection")

    def _columns(self) -> list[str]:
        cols = []
        for c in self.system.components:
            md = self.mds[c.name]
            for v in md.modelVariables:
                if v.causality == "output" and v.type == "Real":
                    full = f"{c.name}.{v.name}"
                    if self.record_patterns is None or any(fnmatch.fnmatchcase(full, p)
                                                           for p in self.record_patterns):
                        cols.append(full)
        if self.record_patterns is not None and not cols:
            raise SystemDefinitionError(f"record patterns {self.record_patterns} match no output")
        return cols

    def _extract(self, comp: Component) -> str:
        from fmpy import extract

        src = str(Path(comp.source).resolve())
        if src not in self._unzip:
            try:
                self._unzip[src] = extract(src)
            except Exception as exc:
                raise SystemDefinitionError(f"component '{comp.name}': cannot extract '{src}': {exc}") from None
        return self._unzip[src]

    def _worker(self, comp: Component):
        """The worker process of an out-of-process component (started on first use)."""
        w = self._workers.get(comp.name)
        if w is None:
            from .worker import WorkerProcess

            if self._worker_dir is None:
                import tempfile

                self._worker_dir = tempfile.mkdtemp(prefix="metro_workers_")
            try:
                w = WorkerProcess(comp.name, self.logbook, fmi_call_logger=self.fmi_call_logger,
                                  log_path=Path(self._worker_dir) / f"{comp.name}.log")
            except OSError as exc:
                raise SimulationError(f"{comp.name}: cannot start a worker process: {exc}",
                                      instance=comp.name) from None
            self._workers[comp.name] = w
        return w

    def _new_instance(self, comp: Component, name: str | None = None) -> _Instance:
        md = self.mds[comp.name]
        try:
            if comp.name in self.out_of_process:
                from .worker import RemoteInstance

                inst = RemoteInstance(self._worker(comp), comp, md, self._extract(comp), name)
            else:
                inst = _Instance(comp, md, self._extract(comp), self.logbook, name, self.fmi_call_logger)
        except CosimError:
            raise
        except Exception as exc:
            raise SimulationError(f"{comp.name}: cannot load the FMU '{Path(comp.source).name}': {exc}",
                                  instance=comp.name) from None
        return inst

    def _fail(self, inst: _Instance, what: str, exc: Exception, t: float | None = None):
        from .worker import WorkerDied

        fatal = getattr(exc, "status", 4) >= 4
        inst.state = "failed" if fatal else inst.state
        msg = self.logbook.failure_message(inst.instance_name)
        when = f" at t = {t:.9g} s" if t is not None else ""
        if isinstance(exc, WorkerDied):
            # every instance in that process is gone: no further call to any of them
            for other in list(self.instances.values()) + self._probes:
                if getattr(other, "worker", None) is inst.worker:
                    other.state = "failed"
            text = f"{inst.name} failed in {what}{when}: {exc}" + (f"; the FMU logged: {msg}" if msg else "")
            err = SimulationError(text.replace("\n", " | "), instance=inst.name, time=t, fmu_message=msg)
            err.worker_log = exc.log_path
            err.worker_exit = exc.returncode
            raise err
        text = f"{inst.name} failed in {what}{when}: {msg or str(exc).strip()}".replace("\n", " | ")
        raise SimulationError(text, instance=inst.name, time=t, fmu_message=msg)

    def _call(self, inst: _Instance, what: str, fn, *args, t=None):
        self._current = inst
        if self._in_init and self.timing:      # initialization (the steps: _install_step_timers)
            t0 = _time.perf_counter()
            try:
                return fn(*args)
            except CosimError:
                raise
            except Exception as exc:
                self._fail(inst, what, exc, t)
            finally:
                acc = self._timing.setdefault(inst.name, {})
                acc["initialization"] = acc.get("initialization", 0.0) + _time.perf_counter() - t0
        try:
            return fn(*args)
        except CosimError:
            raise
        except Exception as exc:
            self._fail(inst, what, exc, t)

    # -- initialization -------------------------------------------------------------------
    def _probe(self, comp: Component, inputs: dict) -> dict:
        """Initialise ``comp`` in a separate instance on its start values and ``inputs``
        (values by variable name, set in initialization mode); return its outputs."""
        inst = self._new_instance(comp, f"{comp.name}_probe{len(self._probes) + 1}")
        t0, t1 = self.start_time, self.stop_time
        self._probes.append(inst)      # freed with the others at close()
        self._call(inst, "fmi2Instantiate (probe)", inst.instantiate, self.logbook.callbacks)
        self._call(inst, "fmi2SetupExperiment (probe)", inst.setup_experiment, t0, t1)
        self._call(inst, "setting values (probe)", inst.set_values, self._values_for(comp))
        self._call(inst, "fmi2EnterInitializationMode (probe)", inst.enter_initialization_mode)
        if inputs:
            self._call(inst, "setting initialization inputs (probe)", inst.set_values, inputs)
        self._call(inst, "fmi2ExitInitializationMode (probe)", inst.exit_initialization_mode)
        self._call(inst, "fmi2GetReal (probe)", inst.pull_outputs)
        out = {n: float(inst.out[i]) for i, n in enumerate(inst.out_names)}
        inst.free()
        return out

    def _init_inputs(self, name: str, available: dict) -> dict:
        """Values for ``name``'s connected inputs and initialization-binding targets from the
        outputs in ``available`` ({component: {output: value}})."""
        vals = {}
        for c in self.system.connections:
            if c.end_element == name and c.start_element in available:
                vals[c.end_connector] = available[c.start_element][c.start_connector]
        for b in self.system.init_bindings:
            if b.target_element == name and b.source_element in available:
                vals[b.target_connector] = available[b.source_element][b.source_connector]
        return vals

    def _probe_rounds(self) -> dict:
        """Outputs of probe instances for the initialization bindings (see module docstring).

        Round 1 initialises each binding source alone (the vehicle on a rigid rail). With
        ``system.init_iterations`` = n > 1, n - 1 further rounds initialise the binding
        targets with what the sources gave (the track preloaded at those wheel positions)
        and then the sources again on the targets' outputs (the vehicle on that track):
        the static loads and wheel positions then account for the track's deflection
        and irregularity, so the real track is preloaded where the wheels really stand.
        """
        system = self.system
        sources = list(dict.fromkeys(b.source_element for b in system.init_bindings))
        targets = [t for t in dict.fromkeys(b.target_element for b in system.init_bindings) if t not in sources]
        probes: dict[str, dict] = {}
        for s in sources:
            probes[s] = self._probe(system.component(s), self._init_inputs(s, probes))
        for _ in range(1, int(system.init_iterations) if sources else 1):
            for t in targets:
                probes[t] = self._probe(system.component(t), self._init_inputs(t, probes))
            for s in sources:
                probes[s] = self._probe(system.component(s), self._init_inputs(s, probes))
        return probes

    def _values_for(self, comp: Component) -> dict:
        values = self.system.values_for(comp.name)
        for key, v in self.inputs.items():
            inst, _, var = key.partition(".")
            if inst == comp.name and not callable(v):
                values[var] = float(v)
        return values

    def _prepare_links(self) -> None:
        """Input buffers, start values and source index arrays of every instance."""
        system = self.system
        for name, inst in self.instances.items():
            cons = [c for c in system.connections if c.end_element == name]
            driven = [k.partition(".")[2] for k, v in self.inputs.items()
                      if k.partition(".")[0] == name and callable(v)]
            names = [c.end_connector for c in cons] + driven
            values = self._values_for(inst.comp)
            starts = []
            for n in names:
                if n in values:
                    starts.append(float(values[n]))
                else:
                    s = inst.vars[n].start
                    starts.append(float(s) if s not in (None, "") else 0.0)
            inst.prepare_inputs(names, starts)
            by_src: dict[str, list] = {}
            for j, c in enumerate(cons):
                by_src.setdefault(c.start_element, []).append((self.instances[c.start_element].out_index[c.start_connector],
                                                               j, c.extrapolate))
            inst.links = []
            for src, rows in by_src.items():
                si = np.array([r[0] for r in rows], dtype=np.intp)
                di = np.array([r[1] for r in rows], dtype=np.intp)
                em = np.array([1.0 if r[2] else 0.0 for r in rows])
                inst.links.append((self.instances[src], si, di, em, bool(em.any())))
            inst.driven = []
            for k, fn in self.inputs.items():
                iname, _, var = k.partition(".")
                if iname == name and callable(fn):
                    nparams = len(inspect.signature(fn).parameters)
                    inst.driven.append((names.index(var), fn, nparams >= 2))

    def initialize(self) -> None:
        """Instantiate, set values and initialise every instance (see module docstring)."""
        self._in_init = True
        try:
            self._initialize()
        finally:
            self._in_init = False
        if self.timing:
            self._install_step_timers()

    def _install_step_timers(self) -> None:
        """Timed wrappers of the step calls (instance attributes over the methods)."""
        pc = _time.perf_counter
        for inst in self.instances.values():
            acc = self._timing.setdefault(inst.name, {})
            names = (("exchange_send", "exchange"), ("exchange_recv", "exchange")) if inst.remote else \
                (("push_inputs", "fmi2SetReal"), ("do_step", "fmi2DoStep"), ("pull_outputs", "fmi2GetReal"))
            for meth, key in names:
                if meth in inst.__dict__:
                    continue
                acc.setdefault(key, 0.0)

                def timed(*args, _f=getattr(inst, meth), _acc=acc, _k=key):
                    t0 = pc()
                    try:
                        return _f(*args)
                    finally:
                        _acc[_k] += pc() - t0
                setattr(inst, meth, timed)

    def timing_summary(self, wall_steps: float | None = None) -> dict | None:
        """The accumulated wall times [s] (``timing=True``): per instance and function, the
        recording, and the master's own share of the steps (``wall_steps`` minus the FMU
        calls and the recording)."""
        if not self.timing:
            return None
        out = {"instances": {}, "unit": "s"}
        fmu = 0.0
        for name, acc in self._timing.items():
            if name.startswith("_"):
                continue
            d = {k: float(v) for k, v in acc.items()}
            d["steps"] = sum(v for k, v in d.items() if k != "initialization")
            fmu += d["steps"]
            out["instances"][name] = d
        rec = float(self._timing.get("_master", {}).get("recording", 0.0))
        out["fmu_calls_s"] = fmu
        out["recording_s"] = rec
        if wall_steps is not None:
            out["steps_s"] = float(wall_steps)
            out["master_s"] = float(wall_steps) - fmu - rec
            n = max(1, self._steps_done)
            out["per_step_us"] = {"fmu_calls": fmu / n * 1e6, "recording": rec / n * 1e6,
                                  "master": (float(wall_steps) - fmu - rec) / n * 1e6,
                                  "total": float(wall_steps) / n * 1e6}
        out["loop"] = self.loop
        return out

    def _initialize(self) -> None:
        system = self.system
        t0, t1 = self.start_time, self.stop_time
        for comp in system.components:       # the workers boot concurrently
            if comp.name in self.out_of_process:
                self._worker(comp)
        for comp in system.components:
            self.instances[comp.name] = self._new_instance(comp)
        for comp in system.components:       # and load their FMUs concurrently
            inst = self.instances[comp.name]
            if inst.remote:
                self._call(inst, "fmi2Instantiate", inst.instantiate_begin)
        for comp in system.components:
            inst = self.instances[comp.name]
            self._call(inst, "fmi2Instantiate", inst.instantiate, self.logbook.callbacks)
            self._call(inst, "fmi2SetupExperiment", inst.setup_experiment, t0, t1)
            self._call(inst, "setting parameters and start values", inst.set_values, self._values_for(comp))
        self._prepare_links()
        probes = self._probe_rounds()
        self._init_set = {}
        for comp in system.components:
            inst = self.instances[comp.name]
            self._call(inst, "fmi2EnterInitializationMode", inst.enter_initialization_mode)
        preload = {}
        for name in system.init_order():
            inst = self.instances[name]
            available = {n: p for n, p in probes.items() if self.instances[n].state != "initialized"}
            available.update({n: {v: float(i.out[j]) for j, v in enumerate(i.out_names)}
                              for n, i in self.instances.items() if i.state == "initialized"})
            vals = self._init_inputs(name, available)
            binding_targets = {b.target_connector for b in system.init_bindings if b.target_element == name}
            params = {k: v for k, v in vals.items() if k in binding_targets}
            if params:
                preload[name] = dict(params)
                self._call(inst, "setting initialization bindings", inst.set_values, params)
            pos = {n: j for j, n in enumerate(inst.in_names)}
            for k, v in vals.items():
                if k in pos:
                    inst.inp[pos[k]] = v
            for j, fn, two in inst.driven:
                inst.inp[j] = fn(t0, self._output_view()) if two else fn(t0)
            self._call(inst, "fmi2SetReal (initialization inputs)", inst.push_inputs)
            self._init_set.update({(name, k): float(v) for k, v in vals.items()})
            self._call(inst, "fmi2ExitInitializationMode", inst.exit_initialization_mode)
            self._call(inst, "fmi2GetReal (initial outputs)", inst.pull_outputs)
        for inst in self.instances.values():
            np.copyto(inst.prev, inst.out)
        self._have_prev = False
        self.time = t0
        self.init_info = {"probe_instances": len(self._probes), "preload": preload}
        # consistency: what the binding targets were initialised with vs the sources' outputs now
        mismatch = {}
        for b in system.init_bindings:
            now = self.instances[b.source_element].output(b.source_connector)
            mismatch[f"{b.target_element}.{b.target_connector}"] = abs(now - preload[b.target_element][b.target_connector])
        for c in system.connections:
            key = (c.end_element, c.end_connector)
            if c.end_element in preload and key in self._init_set:
                now = self.instances[c.start_element].output(c.start_connector)
                mismatch[f"{c.end_element}.{c.end_connector}"] = abs(now - self._init_set[key])
        if mismatch:
            self.init_info["initial_mismatch"] = mismatch

    def _output_view(self) -> dict:
        return {f"{n}.{v}": float(inst.out[i]) for n, inst in self.instances.items()
                for i, v in enumerate(inst.out_names)}

    # -- stepping -------------------------------------------------------------------------
    def _gather(self, inst: _Instance, stepped: set, t: float, ratio: float) -> None:
        extrap = self.system.extrapolation == 1 and self._have_prev
        inp = inst.inp
        for src, si, di, em, any_ex in inst.links:
            vals = src.out[si]
            if extrap and any_ex and src.name not in stepped:
                vals = vals + (vals - src.prev[si]) * em * ratio
            inp[di] = vals
        for j, fn, two in inst.driven:
            inp[j] = fn(t, self._output_view()) if two else fn(t)

    def step(self, h: float | None = None) -> None:
        """One macro step from ``self.time`` (step ``h``, default the system's macro step)."""
        self.step_begin(h)
        self.step_end()

    def step_begin(self, h: float | None = None) -> None:
        """First half of :meth:`step`: with instances out of process, their step messages go
        out (Jacobi: all of them; Gauss-Seidel: the first instance's, when it is out of
        process). Until :meth:`step_end` the outputs (``row()``) are still those at
        ``self.time``: :meth:`run` records them while the workers step."""
        h = float(self.system.macro_step if h is None else h)
        t = self.time
        ratio = h / self._h_prev if self._h_prev else 1.0
        insts = [self.instances[c.name] for c in self.system.components]
        started = []
        self._stepping = (t, h, ratio, insts, started)
        if not any(inst.remote for inst in insts):
            return
        if self.system.algorithm == "jacobi":
            for inst in insts:
                self._gather(inst, set(), t, ratio)
            # the workers step concurrently (and with the instances in this process)
            for inst in insts:
                if inst.remote:
                    started.append(inst)
                    self._call(inst, _STEP, inst.exchange_send, t, h, t=t)
        elif insts[0].remote:
            inst = insts[0]
            self._gather(inst, set(), t, ratio)
            np.copyto(inst.prev, inst.out)
            started.append(inst)
            self._call(inst, _STEP, inst.exchange_send, t, h, t=t)

    def step_end(self) -> None:
        """Second half of :meth:`step`: the rest of the step, then the time advances."""
        t, h, ratio, insts, started = self._stepping
        self._stepping = None
        if self.system.algorithm == "jacobi":
            if not started:
                for inst in insts:
                    self._gather(inst, set(), t, ratio)
            local = [inst for inst in insts if not inst.remote] if started else insts
            for inst in local:
                self._call(inst, "fmi2SetReal", inst.push_inputs, t=t)
            for inst in local:
                self._call(inst, "fmi2DoStep", inst.do_step, t, h, t=t)
            for inst in local:
                np.copyto(inst.prev, inst.out)
                self._call(inst, "fmi2GetReal", inst.pull_outputs, t=t + h)
            for inst in started:
                np.copyto(inst.prev, inst.out)
                self._exchange_recv(inst, t, h)
        else:
            stepped = set()
            for inst in insts:
                if inst.remote:        # one message: set inputs, doStep, get outputs
                    if inst not in started:
                        self._gather(inst, stepped, t, ratio)
                        np.copyto(inst.prev, inst.out)
                        self._call(inst, _STEP, inst.exchange_send, t, h, t=t)
                    self._exchange_recv(inst, t, h)
                else:
                    self._gather(inst, stepped, t, ratio)
                    self._call(inst, "fmi2SetReal", inst.push_inputs, t=t)
                    self._call(inst, "fmi2DoStep", inst.do_step, t, h, t=t)
                    np.copyto(inst.prev, inst.out)
                    self._call(inst, "fmi2GetReal", inst.pull_outputs, t=t + h)
                stepped.add(inst.name)
        self._have_prev = True
        self._h_prev = h
        self._steps_done += 1
        self.time = self.start_time + self._steps_done * float(self.system.macro_step) \
            if h == self.system.macro_step else t + h

    def _exchange_recv(self, inst, t: float, h: float) -> None:
        """The reply of an out-of-process step: errors as in process (the FMI function that
        failed, its communication point), or the worker's death."""
        from .worker import RemoteCallError

        self._current = inst
        try:
            inst.exchange_recv()
        except RemoteCallError as exc:
            what = exc.what or _STEP
            self._fail(inst, what, exc, t + h if what == "fmi2GetReal" else t)
        except CosimError:
            raise
        except Exception as exc:
            self._fail(inst, _STEP, exc, t)

    def row(self, out: np.ndarray | None = None) -> np.ndarray:
        """The recorded outputs now, in column order."""
        if out is None:
            out = np.empty(len(self.columns))
        if not hasattr(self, "_row_map"):
            self._row_map = []
            pos = {c: i for i, c in enumerate(self.columns)}
            for name, inst in self.instances.items():
                idx_src = [i for i, v in enumerate(inst.out_names) if f"{name}.{v}" in pos]
                idx_dst = [pos[f"{name}.{inst.out_names[i]}"] for i in idx_src]
                full = idx_src == list(range(inst.n_out)) and idx_dst == list(range(idx_dst[0], idx_dst[0] + len(idx_dst))) \
                    if idx_dst else False
                self._row_map.append((inst, np.array(idx_src, dtype=np.intp), np.array(idx_dst, dtype=np.intp),
                                      (idx_dst[0], idx_dst[0] + len(idx_dst)) if full else None))
        for inst, si, di, sl in self._row_map:
            if sl is not None:
                out[sl[0]:sl[1]] = inst.out
            elif si.size:
                out[di] = inst.out[si]
        return out

    def close(self) -> None:
        """Free every instance, end the worker processes, remove the extracted FMUs."""
        try:
            for w in self._workers.values():    # replies still pending after a failure
                if w.alive and w.pending:
                    try:
                        w.drain(timeout=5.0)
                    except Exception:
                        pass
            for inst in list(self.instances.values()) + self._probes:
                inst.free()
        finally:
            for name, w in list(self._workers.items()):
                w.close()
                if w.log_path is not None and w.log_path.is_file():
                    text = w.log_path.read_text(errors="replace")
                    if text.strip():
                        self.worker_output[name] = text
            self._workers.clear()
            if self._worker_dir is not None:
                shutil.rmtree(self._worker_dir, ignore_errors=True)
                self._worker_dir = None
            for d in self._unzip.values():
                shutil.rmtree(d, ignore_errors=True)
            self._unzip.clear()

    # -- whole run --------------------------------------------------------------------------
    def step_grid(self) -> int:
        h = float(self.system.macro_step)
        span = self.stop_time - self.start_time
        nf = span / h
        n = int(round(nf)) if abs(nf - round(nf)) < 1e-6 * max(1.0, nf) else int(math.ceil(nf))
        return n

    def run(self, out_dir: str | Path, *, progress: bool | None = None, csv: bool = True, mat: bool = True,
            decimation: int | None = None, background: bool | None = None, fast: bool = True) -> RunResult:
        """Initialise, step to the stop time while recording, close. Returns a :class:`RunResult`.

        ``background``: format and write the results in a writer process (default: when the
        platform allows it, :class:`~orchestrator.recording.ResultRecorder`); ``fast``:
        step with the specialised loop when it applies (every instance in this process, no
        input driven by a function, extrapolation order 0, no FMI call logger): the same
        FMI calls with the same values as :meth:`step`, without its per-step bookkeeping.
        """
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        dec = decimation or self.system.decimation
        if not (isinstance(dec, (int, np.integer)) or (isinstance(dec, float) and dec.is_integer())) or int(dec) < 1:
            raise SystemDefinitionError(f"decimation = {dec!r}: must be an integer >= 1")
        dec = int(dec)
        h = float(self.system.macro_step)
        n_steps = self.step_grid()
        wall0 = _time.perf_counter()
        recorder = None
        writer = None
        t_fail = None
        error = None
        if background is None:
            background = WriterProcess.available()
        if background and (csv or mat) and WriterProcess.available():
            # started now: its start-up overlaps the initialization
            writer = WriterProcess.start(1 + len(self.columns))
        try:
            self.initialize()
            wall_init = _time.perf_counter() - wall0
            descs, consts, cdescs = self._descriptions()
            recorder = ResultRecorder(out_dir, self.columns, descs, dec, csv=csv, mat=mat,
                                      constants=consts, constant_descriptions=cdescs,
                                      start_time=self.start_time, background=background, writer=writer)
            writer = None
            if self.timing:
                self._time_recorder(recorder)
            row = np.empty(len(self.columns))
            recorder.record(self.time, self.row(row))
            bar = _progress_bar(n_steps, progress, self.stop_time - self.start_time, h)
            chunk = max(1, n_steps // 200)
            wall_steps0 = _time.perf_counter()
            plan = self._fast_plan() if fast else None
            self.loop = "fast" if plan is not None else "generic"
            if plan is not None:
                self._run_fast(plan, recorder, n_steps, h, bar, chunk)
            else:
                self._run_generic(recorder, row, n_steps, h, bar, chunk)
            if bar is not None:
                bar.close()
            wall_steps = _time.perf_counter() - wall_steps0
        except SimulationError as exc:
            error = exc
            t_fail = exc.time
            wlog = getattr(exc, "worker_log", None)
            if wlog is not None and Path(wlog).is_file() and Path(wlog).stat().st_size:
                shutil.copyfile(wlog, out_dir / f"worker_{exc.instance}.log")   # the crash's output
                exc.worker_log = out_dir / f"worker_{exc.instance}.log"
        finally:
            if writer is not None:          # the initialization failed: no recorder took it
                writer.abandon()
            try:
                if recorder is not None:
                    recorder.close()
            except SimulationError as exc:  # the results could not be written (RecordingError)
                if error is None and sys.exc_info()[0] is None:
                    error = exc
                    t_fail = exc.time
            finally:
                if error is not None or sys.exc_info()[0] is not None:
                    self.close()
        wall = _time.perf_counter() - wall0
        results = {"csv": str(recorder.csv_path) if recorder and recorder.csv_path else None,
                   "mat": str(recorder.mat_path) if recorder and recorder.mat_path else None}
        if error is not None:
            summary = self._base_summary(wall, None, None, recorder)
            summary.update({"status": "failed", "error": str(error), "failed_instance": error.instance,
                            "failed_at_s": t_fail, "fmu_log": self.logbook.all_lines()[-20:]})
            if getattr(error, "worker_log", None) is not None:
                summary["worker_exit"] = getattr(error, "worker_exit", None)
                if Path(error.worker_log).parent == out_dir:
                    summary["worker_log"] = str(error.worker_log)
            (out_dir / "summary.json").write_text(json.dumps(summary, indent=1))
            error.results = results
            if recorder is not None and recorder.rows_written and "results up to t" not in error.args[0]:
                error.args = (f"{error.args[0]} (results up to t = {recorder.last_time:.6g} s kept in "
                              f"{out_dir})",)
            raise error
        self.close()
        summary = self._base_summary(wall, wall_init, wall_steps, recorder)
        if self.timing:
            summary["timing"] = self.timing_summary(wall_steps)
        lines = self.logbook.all_lines()
        for name, text in self.worker_output.items():      # what FMUs printed in their workers
            lines += [f"[output] {name}: {ln}" for ln in text.splitlines()]
        (out_dir / "fmu.log").write_text("\n".join(lines) + "\n")
        return RunResult(out_dir, recorder.csv_path, recorder.mat_path, summary, None, list(self.columns))

    def _time_recorder(self, recorder) -> None:
        pc = _time.perf_counter
        acc = self._timing.setdefault("_master", {"recording": 0.0})
        for meth in ("record", "force"):
            def timed(t, values, _f=getattr(recorder, meth)):
                t0 = pc()
                try:
                    _f(t, values)
                finally:
                    acc["recording"] += pc() - t0
            setattr(recorder, meth, timed)

    def _run_generic(self, recorder, row, n_steps: int, h: float, bar, chunk: int) -> None:
        """The steps through :meth:`step_begin` / :meth:`step_end` (every case)."""
        # with workers, the row of t_n is recorded while they step from t_n (step_begin)
        overlap = any(inst.remote for inst in self.instances.values())
        pending = False
        for n in range(n_steps):
            hn = h if n < n_steps - 1 else self.stop_time - (self.start_time + (n_steps - 1) * h)
            if abs(hn - h) <= 1e-9 * h:
                hn = h
            if hn <= 0.0:
                break
            try:
                self.step_begin(hn)
            finally:
                if pending:
                    recorder.record(self.time, self.row(row))
                    pending = False
            self.step_end()
            if n == n_steps - 1:
                self.time = self.stop_time
                recorder.force(self.time, self.row(row))
            elif overlap:
                pending = True
            else:
                recorder.record(self.time, self.row(row))
            if bar is not None and (n + 1) % chunk == 0:
                bar.update(chunk)
        if pending:
            recorder.record(self.time, self.row(row))

    # -- the specialised loop ---------------------------------------------------------------
    def _fast_plan(self):
        """What :meth:`_run_fast` needs, or ``None`` when it does not apply.

        Every instance's outputs are moved into one contiguous buffer ``g`` (component order:
        the order of the recorded columns when all outputs are recorded), and each
        instance's connected inputs are passed to ``fmi2SetReal`` ordered by where their
        source lies in ``g`` (the same value references with the same values, in another
        order within the one call): where they form one contiguous run of ``g`` (the
        default system: every instance) ``fmi2SetReal`` reads them from ``g`` itself, with
        no copy; otherwise they are gathered by one ``numpy.take``. The recorded row is
        ``g`` itself (or one ``take``). The FMI functions are called through ctypes function
        objects of the FMU's library with prepared ctypes arguments, the status checked as
        FMPy checks it (> fmi2Warning fails).
        """
        s = self.system
        insts = [self.instances[c.name] for c in s.components]
        if (any(i.remote for i in insts) or any(i.driven for i in insts) or int(s.extrapolation) != 0
                or self.fmi_call_logger is not None or s.algorithm not in ("jacobi", "gauss-seidel")
                or any(i.state != "initialized" for i in insts)):
            return None
        total = sum(i.n_out for i in insts)
        glob = (ctypes.c_double * max(total, 1))()
        offsets = {}
        off = 0
        for inst in insts:
            offsets[inst.name] = off
            n = inst.n_out
            if n:
                buf = (ctypes.c_double * n).from_buffer(glob, 8 * off)
                ctypes.memmove(buf, inst._out_buf, 8 * n)
                inst._out_buf = buf
                inst.out = np.ctypeslib.as_array(buf)
            off += n
        g = np.ctypeslib.as_array(glob)[:total]
        pc = _time.perf_counter
        steps = []
        for inst in insts:
            src = np.full(inst.n_in, -1, dtype=np.intp)
            for s_inst, si, di, _em, _any in inst.links:
                src[di] = offsets[s_inst.name] + si
            if (src < 0).any():
                return None            # an input no connection drives (not in this loop)
            order = np.argsort(src, kind="stable")
            src = src[order]
            n_in = inst.n_in
            vrs = (ctypes.c_uint * max(n_in, 1))(*[inst._in_vrs[j] for j in order])
            if n_in and np.array_equal(src, np.arange(src[0], src[0] + n_in)):
                in_buf, idx, inp = (ctypes.c_double * n_in).from_buffer(glob, 8 * int(src[0])), None, None
            else:
                in_buf = (ctypes.c_double * max(n_in, 1))()
                idx, inp = src, np.ctypeslib.as_array(in_buf)[:n_in]
            dll = inst.fmu.dll
            # fresh function objects without argtypes: the arguments are ctypes objects already
            set_f, step_f, get_f = dll["fmi2SetReal"], dll["fmi2DoStep"], dll["fmi2GetReal"]
            for f in (set_f, step_f, get_f):
                f.restype = ctypes.c_int
            if self.timing:
                acc = self._timing.setdefault(inst.name, {})
                set_f, step_f, get_f = (_timed_call(f, acc, k, pc) for f, k in
                                        ((set_f, "fmi2SetReal"), (step_f, "fmi2DoStep"), (get_f, "fmi2GetReal")))
            steps.append((inst, ctypes.c_void_p(inst.fmu.component), n_in, ctypes.c_size_t(n_in), idx, inp, vrs,
                          in_buf, set_f, step_f, inst.n_out, ctypes.c_size_t(inst.n_out), inst._out_vrs,
                          inst._out_buf, get_f))
        pos = [offsets[c.partition(".")[0]] + self.instances[c.partition(".")[0]].out_index[c.partition(".")[2]]
               for c in self.columns]
        row_idx = None if pos == list(range(total)) else np.array(pos, dtype=np.intp)
        return steps, g, row_idx

    def _run_fast(self, plan, recorder, n_steps: int, h: float, bar, chunk: int) -> None:
        steps, g, row_idx = plan
        from fmpy.fmi1 import FMICallException

        take = np.take
        record = recorder.record
        t0 = self.start_time
        jacobi = self.system.algorithm == "jacobi"
        row = g if row_idx is None else np.empty(len(row_idx))
        last = n_steps - 1
        h_last = self.stop_time - (t0 + last * h)
        if abs(h_last - h) <= 1e-9 * h:
            h_last = h
        ct, ch = ctypes.c_double(t0), ctypes.c_double(h)       # doStep's arguments
        no_set_prior = ctypes.c_int(1)

        progress = [0, False]          # steps completed by every FMU, an FMU call failed

        def fail(inst, what, status, t_at, n, t):
            self.time = t
            self._steps_done = n
            progress[1] = True
            self._fail(inst, what, FMICallException(function=what, status=status), t_at)

        # a last step of length <= 0 is not taken (as in _run_generic)
        n_run = n_steps if h_last > 0.0 else last
        try:
            self._fast_steps(n_run, chunk, t0, h, last, h_last, ct, ch, no_set_prior, jacobi, steps, take, g,
                             row_idx, row, record, recorder, bar, fail, progress, self.stop_time)
        except BaseException:
            if not progress[1]:        # e.g. the recording failed: the state the steps reached
                done = progress[0]
                self._steps_done = done
                self.time = self.stop_time if done == n_steps else t0 + done * h
            raise
        # the state step() would have left (the prev outputs are not kept: extrapolation 0)
        self._steps_done = n_run
        self.time = self.stop_time if n_run == n_steps else t0 + n_run * h
        self._have_prev = n_run > 0
        self._h_prev = (h_last if n_run == n_steps else h) if n_run else None

    @staticmethod
    def _fast_steps(n_run, chunk, t0, h, last, h_last, ct, ch, no_set_prior, jacobi, steps, take, g,
                    row_idx, row, record, recorder, bar, fail, progress, stop_time) -> None:
        """The loop of :meth:`_run_fast` (``progress[0]``: steps every FMU completed)."""
        for c0 in range(0, n_run, chunk):
            for n in range(c0, min(c0 + chunk, n_run)):
                t = t0 + n * h
                ct.value = t
                if n == last:
                    ch.value = hn = h_last
                else:
                    hn = h
                if jacobi:      # all take the outputs at t_n, then all step
                    for (inst, c, n_in, cn_in, idx, inp, vrs, in_buf, set_f, step_f, n_out, cn_out, out_vrs,
                         out_buf, get_f) in steps:
                        if idx is not None:
                            take(g, idx, out=inp, mode="clip")
                    for (inst, c, n_in, cn_in, idx, inp, vrs, in_buf, set_f, step_f, n_out, cn_out, out_vrs,
                         out_buf, get_f) in steps:
                        if n_in:
                            st = set_f(c, vrs, cn_in, in_buf)
                            if st > 1:
                                fail(inst, "fmi2SetReal", st, t, n, t)
                    for (inst, c, n_in, cn_in, idx, inp, vrs, in_buf, set_f, step_f, n_out, cn_out, out_vrs,
                         out_buf, get_f) in steps:
                        st = step_f(c, ct, ch, no_set_prior)
                        if st > 1:
                            fail(inst, "fmi2DoStep", st, t, n, t)
                    for (inst, c, n_in, cn_in, idx, inp, vrs, in_buf, set_f, step_f, n_out, cn_out, out_vrs,
                         out_buf, get_f) in steps:
                        if n_out:
                            st = get_f(c, out_vrs, cn_out, out_buf)
                            if st > 1:
                                fail(inst, "fmi2GetReal", st, t + hn, n, t)
                else:           # Gauss-Seidel: each reads the latest outputs (g is updated in place)
                    for (inst, c, n_in, cn_in, idx, inp, vrs, in_buf, set_f, step_f, n_out, cn_out, out_vrs,
                         out_buf, get_f) in steps:
                        if n_in:
                            if idx is not None:
                                take(g, idx, out=inp, mode="clip")
                            st = set_f(c, vrs, cn_in, in_buf)
                            if st > 1:
                                fail(inst, "fmi2SetReal", st, t, n, t)
                        st = step_f(c, ct, ch, no_set_prior)
                        if st > 1:
                            fail(inst, "fmi2DoStep", st, t, n, t)
                        if n_out:
                            st = get_f(c, out_vrs, cn_out, out_buf)
                            if st > 1:
                                fail(inst, "fmi2GetReal", st, t + hn, n, t)
                progress[0] = n + 1
                if row_idx is not None:
                    take(g, row_idx, out=row, mode="clip")
                if n < last:
                    record(t0 + (n + 1) * h if hn == h else t + hn, row)
                else:
                    recorder.force(stop_time, row)
            if bar is not None:
                bar.update(min(c0 + chunk, n_run) - c0)

    def _descriptions(self):
        descs = []
        for col in self.columns:
            inst, _, var = col.partition(".")
            v = self.instances[inst].vars[var]
            descs.append(f"{v.description or ''} [{v.unit or '1'}]".strip())
        consts, cdescs = {}, {}
        for c in self.system.components:
            values = self.system.values_for(c.name)
            for v in self.mds[c.name].modelVariables:
                if v.causality == "parameter" and v.type in ("Real", "Integer"):
                    val = values.get(v.name, v.start)
                    try:
                        x = float(val)
                    except (TypeError, ValueError):
                        continue
                    if math.isfinite(x):
                        consts[f"{c.name}.{v.name}"] = x
                        cdescs[f"{c.name}.{v.name}"] = f"{v.description or ''} [{v.unit or '1'}]"
        return descs, consts, cdescs

    def _base_summary(self, wall, wall_init, wall_steps, recorder) -> dict:
        sim = self.time - self.start_time
        s = self.system
        return {
            "status": "ok", "system": s.name, "algorithm": s.algorithm, "extrapolation": int(s.extrapolation),
            "macro_step_s": float(s.macro_step), "start_time_s": self.start_time, "stop_time_s": self.stop_time,
            "simulated_time_s": sim, "macro_steps": self._steps_done,
            "recorded_rows": recorder.rows_written if recorder else 0,
            "decimation": recorder.decimation if recorder else None,
            "wall_time_s": wall, "wall_time_initialization_s": wall_init, "wall_time_steps_s": wall_steps,
            # wall time per simulated second: <= 1 is faster than real time
            "real_time_factor": (wall / sim) if wall > 0 and sim > 0 else None,
            "components": {c.name: str(Path(c.source).name) for c in s.components},
            "out_of_process": [c.name for c in s.components if c.name in self.out_of_process],
            "initialization": self.init_info,
        }


def _timed_call(f, acc: dict, key: str, pc):
    """``f`` with its wall time added to ``acc[key]`` (the timing instrumentation)."""
    acc.setdefault(key, 0.0)

    def timed(*args):
        t0 = pc()
        r = f(*args)
        acc[key] += pc() - t0
        return r
    return timed


#: what a failure of an out-of-process step is reported in when the worker cannot say which
#: FMI call failed (it died): its one message sets the inputs, steps and gets the outputs
_STEP = "the step"


def select_out_of_process(system: System, selection=None) -> frozenset:
    """The instances to run out of process: ``None`` the components' ``out_of_process``
    flags, ``"all"``/``True`` all, ``False`` none, or names (iterable or ``"a,b"``);
    an unknown name is refused."""
    names = [c.name for c in system.components]
    if selection is None:
        return frozenset(c.name for c in system.components if getattr(c, "out_of_process", False))
    if selection is True or (isinstance(selection, str) and selection.strip().lower() == "all"):
        return frozenset(names)
    if selection is False:
        return frozenset()
    if isinstance(selection, str):
        selection = [x.strip() for x in selection.split(",") if x.strip()]
    chosen = list(selection)
    unknown = [n for n in chosen if n not in names]
    if unknown:
        raise SystemDefinitionError(f"out of process: unknown component(s) {', '.join(map(repr, unknown))} "
                                    f"(components: {', '.join(names)}; or 'all')")
    return frozenset(chosen)


def _progress_bar(n_steps: int, progress: bool | None, span: float, h: float):
    if progress is False:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return None
    # shown only when the run lasts more than a few seconds (tqdm's delay)
    return tqdm(total=n_steps, unit="step", desc=f"co-simulation {span:g} s @ {h:g} s", delay=3.0,
                file=sys.stderr, dynamic_ncols=True, mininterval=0.5, leave=False,
                disable=None if progress is None else not progress)


def consistent_start_values(system: System) -> dict:
    """What the master's initialization sets, as values another master can start from:
    ``{component: {"parameters": {...}, "start_values": {...}}}`` (the track preload
    parameters, the wheel positions and forces it starts at, the vehicle's initial rail
    inputs). Instantiates and initialises the system once, takes no step."""
    master = Master(system)
    try:
        master.initialize()
        out = {c.name: {"parameters": {}, "start_values": {}} for c in system.components}
        for (comp, var), value in master._init_set.items():
            v = master.instances[comp].vars[var]
            out[comp]["parameters" if v.causality == "parameter" else "start_values"][var] = value
        return out
    finally:
        master.close()


def run_system(system: System | str | Path, out_dir: str | Path | None = None, *, stop_time: float | None = None,
               macro_step: float | None = None, algorithm: str | None = None, extrapolation: int | None = None,
               decimation: int | None = None, record=None, inputs: dict | None = None,
               progress: bool | None = None, report: bool = True, csv: bool = True, mat: bool = True,
               echo_log=None, fmi_call_logger=None, out_of_process=None, timing: bool | None = None,
               background: bool | None = None) -> RunResult:
    """Run a system (or an SSP file) and write ``results.csv``, ``results.mat``, the report.

    Settings given here override the system's. ``report``: write the figures and
    ``summary.json`` into ``out_dir/report`` (summary also at ``out_dir/summary.json``).
    ``out_of_process``: instances to run in their own worker process (``"all"``, names;
    default: the components' ``out_of_process`` flags), see :class:`Master`.
    ``timing``: the wall time per instance and FMI function in ``summary["timing"]``
    (:class:`Master`); ``background``: the results written by a writer process
    (:meth:`Master.run`). With neither ``csv`` nor ``mat``, no results file and no figures.
    Raises :class:`SystemDefinitionError` before any step for a bad system and
    :class:`SimulationError` when an FMU fails (results so far kept on disk).
    """
    if not isinstance(system, System):
        system = load_system(system)
    changes = {k: v for k, v in dict(stop_time=stop_time, macro_step=macro_step, algorithm=algorithm,
                                     extrapolation=extrapolation, decimation=decimation).items()
               if v is not None}
    system = system.copy(**changes)
    out_dir = Path(out_dir) if out_dir is not None else Path("out") / system.name
    master = Master(system, record=record, inputs=inputs, echo_log=echo_log, fmi_call_logger=fmi_call_logger,
                    out_of_process=out_of_process, timing=timing)
    result = master.run(out_dir, progress=progress, csv=csv, mat=mat, background=background)
    if csv or mat:
        from .report import write_report

        rep = write_report(result.mat_path if mat else result.csv_path, out_dir / "report", result.summary,
                           figures=report)
        result.report_dir = out_dir / "report"
        result.summary = rep
    (out_dir / "summary.json").write_text(json.dumps(result.summary, indent=1, default=_jsonable))
    return result


def _jsonable(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(type(x).__name__)
