"""Co-simulation algorithms: how the instances exchange values and step in one macro step.

An algorithm is an object: :meth:`Algorithm.prepare` makes its plan once, from the
execution's instances, their input maps and manipulators (which output feeds which input,
which inputs a script sets); :meth:`Algorithm.step` then takes one macro step from ``t``
of length ``h``. Each instance is driven through its :class:`~orchestrator.master.instances.Port`
(``push`` = fmi2SetReal of its inputs, ``step`` = fmi2DoStep, ``pull`` = fmi2GetReal into
the one output array every input is read from), so in-process and out-of-process instances
step through the same code.

- :class:`Jacobi`: every instance takes its inputs from the outputs at t_n, then all step
  (out-of-process instances step concurrently: every step message goes out before any
  reply is read).
- :class:`GaussSeidel`: the instances step one after another in the component order,
  each taking the outputs of those already stepped (at t_n+1) and the others' at t_n.
  Consecutive instances that take nothing from each other (the track and the traction,
  both fed by the vehicle) form a wave: out of process, a wave's workers step at once.

Input extrapolation (``extrapolation``): order 0 holds the last output over the step;
order 1 predicts it one macro step ahead, u = y_n + (y_n - y_n-1) h_n / h_n-1, which is
what a one-step lag needs. It applies to inputs taken from an instance that has not
stepped yet in this macro step and whose connection allows it (``extrapolate=True``: the
rail motion the track sends describes the start of the step and is never extrapolated).

A failed FMI call (status above fmi2Warning) or a failed out-of-process step is handed to
the execution's ``fail(instance, what, status_or_exception, t, h)``, which raises.
"""
from __future__ import annotations

import ctypes
from dataclasses import dataclass

import numpy as np

from ..errors import CosimError, SystemDefinitionError

__all__ = ["Algorithm", "GaussSeidel", "Jacobi", "ALGORITHMS", "algorithm_for"]


@dataclass
class _Feed:
    """The inputs one port takes from one source instance."""

    source_index: int          # position of the source instance in the component order
    positions: np.ndarray      # where in the output array
    targets: np.ndarray        # where in the port's inputs
    extrapolate: np.ndarray    # 1.0 where the connection may be extrapolated, else 0.0
    source_slice: slice        # the source's outputs in the output array


#: at most this many runs of consecutive outputs are copied run by run (one numpy view
#: assignment each, ~0.14 us); more go as one fancy-index gather (~0.4 us)
_MAX_RUNS = 3


def _runs(positions: np.ndarray) -> list[slice]:
    """``positions`` as runs of consecutive values: [slice(a, b), ...] in order."""
    breaks = np.flatnonzero(np.diff(positions) != 1) + 1
    return [slice(int(r[0]), int(r[-1]) + 1) for r in np.split(positions, breaks)]


class _Plan:
    """One instance's part of a plan: its port and how its inputs are gathered
    (``general``: more than one gather from the output array: extrapolation or scripts).

    Otherwise the inputs (all connected, in order) are one gather from the output array
    ``values``, prepared here: none where the port reads them from the output array itself
    (``reads_outputs``); else ``copies``, pairs of views (port inputs, outputs) of each
    run of consecutive outputs, or ``take``, the positions for one fancy-index gather."""

    def __init__(self, index, port, feeds, drive, out_slice, general, values):
        self.index = index
        self.port = port
        self.instance = port.instance
        self.feeds = feeds            # list[_Feed]
        self.drive = drive            # manipulators' setter f(inp, t), or None
        self.out_slice = out_slice
        self.general = general
        self.copies, self.take = (), None
        connected = np.concatenate([f.positions for f in feeds]) if feeds else np.zeros(0, np.intp)
        in_order = feeds and np.array_equal(np.concatenate([f.targets for f in feeds]), np.arange(port.inp.size))
        if not (general or port.reads_outputs or not connected.size or not in_order):
            runs = _runs(connected)
            if len(runs) > _MAX_RUNS:
                self.take = connected
            else:
                inp, start, copies = port.inp, 0, []
                for r in runs:
                    n = r.stop - r.start
                    copies.append((inp[start:start + n], values[r]))
                    start += n
                self.copies = tuple(copies)
        #: whether anything is put into the port's inputs before ``push()``
        self.gathers = general or bool(self.copies) or self.take is not None


class Algorithm:
    """Base of the algorithms: the plan and the input gathering they share.

    ``extrapolation``: 0 or 1 (see the module docstring). Subclasses implement
    :meth:`step` and say in :attr:`gauss_seidel` whether an instance sees the outputs of
    those stepped before it in the same macro step.
    """

    name = ""
    gauss_seidel = False

    def __init__(self, extrapolation: int = 0):
        if extrapolation not in (0, 1):
            raise SystemDefinitionError(f"extrapolation = {extrapolation!r}: must be 0 or 1")
        self.extrapolation = int(extrapolation)
        self.plans: list[_Plan] = []
        self.gathering: list[_Plan] = []      # the plans whose inputs are gathered

    def __repr__(self) -> str:
        return f"{type(self).__name__}(extrapolation={self.extrapolation})"

    # -- the plan -------------------------------------------------------------------------
    def prepare(self, execution) -> None:
        """Build the plan: a port per instance (component order), the feeds of its inputs
        and its manipulators. Called once, after the initialization."""
        self.fail = execution.fail
        self.values = execution.outputs             # the one output array (numpy view)
        self.previous = np.array(self.values)       # the outputs at t_n-1 (extrapolation)
        self.clock_t, self.clock_h = ctypes.c_double(0.0), ctypes.c_double(0.0)
        self.ratio = 1.0                            # h_n / h_n-1
        self.have_previous = False
        order = [c.name for c in execution.system.components]
        index = {n: i for i, n in enumerate(order)}
        self.plans = []
        for i, name in enumerate(order):
            inst = execution.instances[name]
            imap = execution.input_maps[name]
            drive = execution.manipulation(name)
            extrapolating = self.extrapolation == 1 and any(
                e and (not self.gauss_seidel or index[s] >= i)
                for s, e in zip(imap.source_components, imap.extrapolate) if s is not None)
            port = inst.port(imap.source, execution.output_buffer, self.clock_t, self.clock_h,
                             share=drive is None and not extrapolating)
            feeds = []
            for src in dict.fromkeys(s for s in imap.source_components if s is not None):
                rows = [j for j, s in enumerate(imap.source_components) if s == src]
                off = execution.offsets[src]
                feeds.append(_Feed(index[src], imap.source[rows].astype(np.intp), np.array(rows, dtype=np.intp),
                                   np.array([1.0 if imap.extrapolate[j] else 0.0 for j in rows]),
                                   slice(off, off + execution.instances[src].n_out)))
            off = execution.offsets[name]
            general = drive is not None or (self.extrapolation == 1 and any(f.extrapolate.any() for f in feeds))
            self.plans.append(_Plan(i, port, feeds, drive, slice(off, off + inst.n_out), general, self.values))
        self.gathering = [p for p in self.plans if p.gathers]

    # -- gathering the inputs -------------------------------------------------------------
    def _gather(self, plan: _Plan, t: float, stepped: int) -> None:
        """Put ``plan``'s inputs into its port: the source outputs (extrapolated where
        that applies: sources at index >= ``stepped`` have not stepped yet), then what the
        manipulators set."""
        if not plan.general:
            for inputs, outputs in plan.copies:
                inputs[...] = outputs
            if plan.take is not None:
                plan.port.inp[:] = self.values[plan.take]
            return
        inp, g = plan.port.inp, self.values
        extrapolate = self.extrapolation == 1 and self.have_previous
        for f in plan.feeds:
            vals = g[f.positions]
            if extrapolate and f.source_index >= stepped and f.extrapolate.any():
                vals = vals + (vals - self.previous[f.positions]) * f.extrapolate * self.ratio
            inp[f.targets] = vals
        if plan.drive is not None:
            plan.drive(inp, t)

    def _begin(self, t: float, h: float) -> None:
        self.clock_t.value = t
        self.clock_h.value = h

    def _end(self, h: float) -> None:
        self.have_previous = True
        self.h_previous = h

    def _keep_previous(self, plan: _Plan) -> None:
        """Keep ``plan``'s outputs at t_n before ``pull()`` replaces them (extrapolation)."""
        self.previous[plan.out_slice] = self.values[plan.out_slice]

    def set_step_ratio(self, h: float) -> None:
        """h_n / h_n-1 for the extrapolation (1 for the first step)."""
        self.ratio = h / self.h_previous if self.have_previous and self.h_previous else 1.0

    def step(self, t: float, h: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


class Jacobi(Algorithm):
    """All instances take the outputs at t_n, then all step (see the module docstring)."""

    name = "jacobi"
    gauss_seidel = False

    def step(self, t: float, h: float) -> None:
        self._begin(t, h)
        if self.extrapolation:
            self.set_step_ratio(h)
        plans, fail, keep = self.plans, self.fail, self.extrapolation
        for p in self.gathering:
            self._gather(p, t, 0)
        plan, what = None, "fmi2SetReal"
        try:
            for plan in plans:
                st = plan.port.push()
                if st > 1:
                    fail(plan.instance, what, st, t, h)
            what = "fmi2DoStep"
            for plan in plans:
                st = plan.port.step()
                if st > 1:
                    fail(plan.instance, what, st, t, h)
            what = "fmi2GetReal"
            for plan in plans:
                if keep:
                    self._keep_previous(plan)
                st = plan.port.pull()
                if st > 1:
                    fail(plan.instance, what, st, t, h)
        except CosimError:
            raise
        except Exception as exc:       # an out-of-process step: the worker's error or death
            fail(plan.instance, what, exc, t, h)
        self._end(h)


def _waves(plans: list[_Plan]) -> list[tuple[_Plan, ...]]:
    """``plans`` (component order) cut into waves: runs of consecutive instances none of
    which takes an input from an earlier one of the same run. The instances of a wave see
    the same values whether they step one after another or at once."""
    waves: list[list[_Plan]] = []
    for plan in plans:
        sources = {f.source_index for f in plan.feeds}
        if waves and not sources & {p.index for p in waves[-1]}:
            waves[-1].append(plan)
        else:
            waves.append([plan])
    return [tuple(w) for w in waves]


class GaussSeidel(Algorithm):
    """The instances step one after another in the component order (module docstring).

    Out-of-process instances that do not depend on each other within the step step at
    once: in each wave (:func:`_waves`) every worker gets its step before any reply is
    read, and the in-process instances of the wave step meanwhile. The values every
    instance sees are those of the sequential order, so the results are the same. With no
    worker to overlap, every wave is one instance: the plain sequential order."""

    name = "gauss-seidel"
    gauss_seidel = True

    def prepare(self, execution) -> None:
        super().prepare(execution)
        waves = _waves(self.plans)
        if not any(len(w) > 1 and any(p.instance.remote for p in w) for w in waves):
            waves = [(p,) for p in self.plans]
        #: the waves, each as (its plans, those out of process, those in process)
        self.waves = [(w, tuple(p for p in w if p.instance.remote), tuple(p for p in w if not p.instance.remote))
                      for w in waves]

    def step(self, t: float, h: float) -> None:
        """One macro step, wave by wave: the wave's inputs gathered and pushed, its
        workers' steps sent, its in-process instances stepped meanwhile, then its workers'
        replies read (a worker's error or death is raised by ``pull()``)."""
        self._begin(t, h)
        if self.extrapolation:
            self.set_step_ratio(h)
        fail, keep = self.fail, self.extrapolation
        plan, what = None, "fmi2SetReal"
        try:
            for plans, remote, local in self.waves:
                what = "fmi2SetReal"
                for plan in plans:
                    if plan.gathers:
                        self._gather(plan, t, plan.index)
                    st = plan.port.push()
                    if st > 1:
                        fail(plan.instance, what, st, t, h)
                what = "fmi2DoStep"
                for plan in remote:
                    plan.port.step()           # sends the request (raises if the worker is gone)
                for plan in local:             # they step while the workers do
                    what = "fmi2DoStep"
                    st = plan.port.step()
                    if st > 1:
                        fail(plan.instance, what, st, t, h)
                    what = "fmi2GetReal"
                    if keep:
                        self._keep_previous(plan)
                    st = plan.port.pull()
                    if st > 1:
                        fail(plan.instance, what, st, t, h)
                what = "fmi2GetReal"
                for plan in remote:
                    if keep:
                        self._keep_previous(plan)
                    st = plan.port.pull()
                    if st > 1:
                        fail(plan.instance, what, st, t, h)
        except CosimError:
            raise
        except Exception as exc:       # an out-of-process step: the worker's error or death
            fail(plan.instance, what, exc, t, h)
        self._end(h)


#: the algorithms by the name a system or the command line gives
ALGORITHMS = {a.name: a for a in (GaussSeidel, Jacobi)}


def algorithm_for(name: str, extrapolation: int = 0) -> Algorithm:
    """The algorithm called ``name`` (``gauss-seidel``, ``jacobi``)."""
    try:
        cls = ALGORITHMS[name]
    except KeyError:
        raise SystemDefinitionError(f"algorithm = {name!r}: must be one of {', '.join(ALGORITHMS)}") from None
    return cls(extrapolation)
