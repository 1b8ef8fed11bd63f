"""The public entry point: run a system and get its results.

::

    from orchestrator.master import run_system, default_system
    system = default_system("build/fmus", rigid_rail=True)
    result = run_system(system, "out/run1", stop_time=1.0, macro_step=1e-4)
    result.summary["final_speed_m_s"], result.csv_path, result.mat_path, result.read()

:func:`run_system` builds an :class:`~orchestrator.master.execution.Execution` with the
observers a run needs (results, progress, timing), runs it to the stop time and writes
``summary.json`` and the report. :func:`run_execution` does the same for an execution
made by hand. An FMU failing stops the run with :class:`~orchestrator.errors.SimulationError`
carrying the message the FMU logged; the results recorded so far stay on disk, flushed.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import signal
import sys
import time as _time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import RecordingError, SimulationError, SystemDefinitionError
from ..system import System
from .execution import Execution, Interrupted, StopSignals
from .guards import MAX_RESULTS_BYTES as _MAX_RESULTS_BYTES, check_before_run
from .observers import ProgressObserver, ResultsObserver, TimingObserver

__all__ = ["RunResult", "run_execution", "run_system", "checkpoint_steps", "load_system", "write_summary",
           "finish_with_report", "consistent_start_values", "RUN_OUTPUTS", "prepare_output_folder"]

#: every file and folder a run (``run``, ``reference``) writes into its output folder, as
#: names or glob patterns: :func:`prepare_output_folder` removes them before a run starts,
#: so that the folder never mixes two runs' files (other files there are left alone)
RUN_OUTPUTS = ("results.csv", "results.mat", "summary.json", "summary.json.tmp", "fmu.log", "fmu.log.tmp", "worker_*.log",
               "report", "checkpoints")


def _os_error_text(exc: OSError) -> str:
    from ..results.recorder import os_error_text

    return os_error_text(exc)


def prepare_output_folder(out_dir: str | Path) -> list[Path]:
    """Make ``out_dir`` and remove from it what an earlier run wrote there
    (:data:`RUN_OUTPUTS`; links are removed, never followed); other files stay. Returns
    what was removed. Raises :class:`SystemDefinitionError` naming the path when the
    folder cannot be made or an old file cannot be removed."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise SystemDefinitionError(f"output folder '{out_dir}' is a file, not a folder")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SystemDefinitionError(f"output folder '{out_dir}' cannot be made: {_os_error_text(exc)}") from None
    removed = []
    for pattern in RUN_OUTPUTS:
        for p in sorted(out_dir.glob(pattern)) if any(ch in pattern for ch in "*?[") else [out_dir / pattern]:
            try:
                if p.is_symlink() or p.is_file():
                    p.unlink()
                elif p.is_dir():
                    shutil.rmtree(p)
                else:
                    continue
            except OSError as exc:
                raise SystemDefinitionError(f"output folder '{out_dir}': the earlier run's '{p.name}' cannot be "
                                            f"removed: {_os_error_text(exc)}") from None
            removed.append(p)
    return removed


#: bytes ``summary.json`` takes from the start of a run (a "running" summary padded with
#: blanks): on a disk that fills up during the run, the final summary overwrites these
#: bytes in place and needs no new space (a failed run's summary takes 2-10 kB)
SUMMARY_RESERVE = 64 * 1024


def reserve_summary(out_dir: Path, summary: dict) -> None:
    """Write ``summary.json`` saying ``running``, padded to :data:`SUMMARY_RESERVE` bytes
    (valid JSON: blanks after the object). Raises :class:`RecordingError` naming the file
    when the disk cannot take even that."""
    text = json.dumps(summary, indent=1, default=_jsonable)
    path = Path(out_dir) / "summary.json"
    try:
        with open(path, "w") as f:
            f.write(text + "\n" + " " * max(0, SUMMARY_RESERVE - len(text) - 2) + "\n")
    except OSError as exc:
        try:
            path.unlink()
        except OSError:
            pass
        raise RecordingError(f"cannot write {path}: {_os_error_text(exc)}; the run was not started",
                             instance="recording") from None


def _write_text_safely(path: Path, text: str) -> str | None:
    """Write ``path`` whole or not at all (a temporary file renamed; on a full disk, over
    the bytes the file already takes, e.g. the reserved summary); the reason it could not
    be written, or None."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
        return None
    except OSError as exc:
        try:
            tmp.unlink()
        except OSError:
            pass
        data = text.encode()
        try:
            if path.is_file() and not path.is_symlink() and path.stat().st_size >= len(data):
                with open(path, "r+b") as f:          # in place: no new block needed
                    f.write(data)
                    f.truncate(len(data))
                return None
        except OSError:
            pass
        return f"{path.name} could not be written: {_os_error_text(exc)}"


def load_system(path: str | Path) -> System:
    """A system from an SSP file."""
    from ..ssp import read_ssp

    return read_ssp(path)


@dataclass
class RunResult:
    """What :func:`run_system` returns: where the results are, and the run's summary."""

    out_dir: Path
    csv_path: Path | None
    mat_path: Path | None
    summary: dict
    report_dir: Path | None = None
    columns: list[str] = field(default_factory=list)

    def read(self, columns=None) -> dict:
        """The recorded results as {column: array} (from the MAT file when written)."""
        from ..results import read_csv, read_mat

        if self.mat_path is not None and self.mat_path.is_file():
            keep = ["time"] + list(columns or self.columns)
            data = read_mat(self.mat_path, columns=keep)   # streamed: only these columns
            return {k: data[k] for k in keep}
        return read_csv(self.csv_path, columns)


def timing_requested(timing: bool | None) -> bool:
    """``timing``, or when None the environment variable ``METRO_COSIM_TIMING`` (1 = on)."""
    if timing is None:
        return os.environ.get("METRO_COSIM_TIMING", "").strip().lower() in ("1", "true", "yes", "on")
    return bool(timing)


def checkpoint_steps(every: float, macro_step: float, decimation: int = 1) -> tuple[int, bool]:
    """The macro steps between two checkpoints taken every ``every`` seconds of simulated
    time: the nearest multiple of ``decimation`` steps of ``macro_step`` [s] (at least
    one), so that each checkpoint falls on a recorded row; and whether ``every`` had to be
    rounded. Raises ``ValueError`` for a value that is not positive and finite."""
    every = float(every)
    if not (math.isfinite(every) and every > 0):
        raise ValueError(f"{every:g} s: must be > 0 and finite")
    unit = float(macro_step) * int(decimation)
    n = every / unit
    k = max(1, int(round(n)))
    return k * int(decimation), abs(n - k) > 1e-9 * max(1.0, n)


def run_execution(ex: Execution, out_dir: str | Path, *, progress: bool | None = None, csv: bool = True,
                  mat: bool = True, decimation: int | None = None, background: bool | None = None,
                  timing: bool | None = None, checkpoint_every: int | None = None, resume: dict | None = None,
                  run_record: dict | None = None, figures: bool = True) -> RunResult:
    """Initialise ``ex``, step it to the stop time while recording into ``out_dir``, close it.

    ``out_dir`` is first cleared of an earlier run's files (:func:`prepare_output_folder`).
    ``background``: format and write the results in a writer process (default: where the
    platform allows it). ``timing``: the wall time per instance and FMI function in
    ``summary["timing"]`` (default: ``METRO_COSIM_TIMING``). On a failure ``summary.json``
    says ``failed`` with the reason and the error is raised with the results kept (when
    ``summary.json`` cannot be written either, the error's message says why). ``figures``:
    the report's figures will be drawn afterwards (their processes start while the run goes).

    SIGINT and SIGTERM (in the main thread) stop the run at the current macro step
    (:class:`~orchestrator.master.execution.StopSignals`): the files are closed with the
    rows up to there, the instances freed, the workers ended, the extracted FMUs removed,
    ``summary.json`` says ``interrupted`` with the time reached, and
    :class:`~orchestrator.master.execution.Interrupted` is raised.

    ``checkpoint_every`` (macro steps, a multiple of the decimation): checkpoint the run
    into ``out_dir/checkpoints`` (:mod:`orchestrator.master.checkpoint`), with
    ``run_record`` (what rebuilds the run) in ``checkpoints/run.json``; the run holds the
    lock on that file while it goes on. ``resume``: a checkpoint (:func:`checkpoint.read
    <orchestrator.master.checkpoint.read>`) of this system to continue from: the folder is
    not cleared, the results files (cut back to the checkpoint beforehand,
    :func:`orchestrator.results.recorder.cut_results`) are continued, the execution is
    restored after its initialization; ``summary["resumed"]`` says from where.
    """
    from . import checkpoint as cp

    out_dir = Path(out_dir)
    options = dict(decimation=decimation or ex.system.decimation, csv=csv, mat=mat, background=background,
                   figures=figures)
    extra: dict = {}
    if resume is not None:
        results = cp.ResumedResults(out_dir, resume["meta"]["recorder"], **options)
        extra["resumed"] = {"from_time_s": float.fromhex(resume["meta"]["time"]),
                            "from_step": int(resume["meta"]["steps_done"]), "checkpoint": resume.get("path")}
    else:
        results = ResultsObserver(out_dir, **options)
        prepare_output_folder(out_dir)
    checkpoints = lock = None
    if checkpoint_every:
        if resume is None:
            cp.write_run_record(out_dir, dict(run_record or {}, checkpoint_every_steps=int(checkpoint_every)))
        lock = cp.hold_run_lock(out_dir)
        checkpoints = cp.CheckpointObserver(out_dir, results, checkpoint_every)
    try:
        return _run(ex, out_dir, results, checkpoints, extra, resume, progress, timing)
    finally:
        if lock is not None:
            lock.release()


def _run(ex, out_dir, results, checkpoints, extra, resume, progress, timing) -> RunResult:
    """:func:`run_execution` once its observers are made."""
    from . import checkpoint as cp

    timer = TimingObserver(results) if timing_requested(timing) else None
    bar = ProgressObserver(progress) if progress is not False else None
    for o in (results, checkpoints, timer, bar):
        if o is not None:
            ex.add_observer(o)
    reserve_summary(out_dir, {"status": "running", "system": ex.system.name, "start_time_s": ex.start_time,
                              "stop_time_s": ex.stop_time, "macro_step_s": float(ex.system.macro_step), **extra})

    def summary_of(*args) -> dict:
        summary = base_summary(*args)
        summary.update(extra)
        if resume is not None:         # the wall times are the resumed part's: so is the factor
            sim = ex.time - extra["resumed"]["from_time_s"]
            wall = summary["wall_time_s"]
            summary["real_time_factor"] = (wall / sim) if wall and sim > 0 else None
        if checkpoints is not None:
            summary["checkpoints"] = {"every_steps": checkpoints.every,
                                      "every_s": checkpoints.every * float(ex.system.macro_step),
                                      "written": checkpoints.written, "wall_time_s": checkpoints.seconds,
                                      "last_at_s": checkpoints.last[1] if checkpoints.last else None}
        return summary
    wall0 = _time.perf_counter()
    wall_init = wall_steps = wall_steps0 = None
    error = None
    with StopSignals() as stop:
        ex.stop_signals = stop
        try:
            try:
                ex.initialize()
                if resume is not None:
                    cp.restore(ex, resume)
                wall_init = _time.perf_counter() - wall0
                wall_steps0 = _time.perf_counter()
                ex.simulate()
                wall_steps = _time.perf_counter() - wall_steps0
            except Interrupted as exc:
                error = exc
                if wall_steps0 is not None:
                    wall_steps = _time.perf_counter() - wall_steps0
            except SimulationError as exc:
                if stop.signum:    # e.g. a worker ended by the same SIGTERM: the signal's doing
                    error = Interrupted(stop.signum, ex.time, "stepping" if ex._started else "initialization")
                else:
                    error = exc
                    wlog = exc.worker_log
                    if wlog is not None and Path(wlog).is_file() and Path(wlog).stat().st_size:
                        try:
                            shutil.copyfile(wlog, out_dir / f"worker_{exc.instance}.log")   # the crash's output
                            exc.worker_log = out_dir / f"worker_{exc.instance}.log"
                        except OSError:
                            pass
            except KeyboardInterrupt:      # a second signal, in the middle of a call
                if not stop.signum:
                    raise
                error = Interrupted(stop.signum, ex.time, "stepping" if ex._started else "initialization")
            finally:
                stop.disarm()      # closing the files and the instances must finish
                if bar is not None:
                    bar.close()
                try:
                    results.close()
                except SimulationError as exc:  # the results could not be written (RecordingError)
                    if (error is None or isinstance(error, Interrupted)) and sys.exc_info()[0] is None:
                        error = exc
                finally:
                    if error is not None or sys.exc_info()[0] is not None:
                        ex.close()
        finally:
            ex.stop_signals = None
    pending_signal = stop.signum if error is None else 0
    wall = _time.perf_counter() - wall0
    rec = results.recorder
    if isinstance(error, Interrupted):
        summary = summary_of(ex, wall, wall_init, wall_steps, rec)
        summary.update({"status": "interrupted", "signal": error.signal_name, "interrupted_at_s": error.time,
                        "interrupted_during": error.during})
        _results_of(error, rec)
        error.summary = summary
        problem = _write_text_safely(out_dir / "summary.json", json.dumps(summary, indent=1, default=_jsonable))
        if problem:
            error.args = (f"{error.args[0]}; {problem}",)
        raise error
    if error is not None:
        summary = summary_of(ex, wall, None, None, rec)
        summary.update({"status": "failed", "error": str(error), "failed_instance": error.instance,
                        "failed_at_s": error.time, "fmu_log": ex.fmu_log.all_lines()[-20:]})
        if isinstance(error, RecordingError) and rec is not None and rec.kept:
            summary["kept"] = {name: {"rows": rows, "last_time_s": t} for name, (rows, t) in rec.kept.items()}
        if error.worker_log is not None:
            summary["worker_exit"] = error.worker_exit
            if Path(error.worker_log).parent == out_dir:
                summary["worker_log"] = str(error.worker_log)
        problem = _write_text_safely(out_dir / "summary.json", json.dumps(summary, indent=1, default=_jsonable))
        _results_of(error, rec)
        if isinstance(error, RecordingError) and rec is not None and rec.kept:
            error.args = (f"{error.args[0]} (in {out_dir})",)      # the message says what each file kept
        elif rec is not None and rec.rows_written and "results up to t" not in error.args[0]:
            error.args = (f"{error.args[0]} (results up to t = {rec.last_time:.6g} s kept in {out_dir})",)
        if problem:
            error.args = (f"{error.args[0]}; {problem}",)
        raise error
    ex.close()
    summary = summary_of(ex, wall, wall_init, wall_steps, rec)
    if timer is not None:
        summary["timing"] = timer.summary(wall_steps, ex.steps_done)
    lines = ex.fmu_log.all_lines()
    for name, text in ex.worker_output.items():      # what FMUs printed in their workers
        lines += [f"[output] {name}: {ln}" for ln in text.splitlines()]
    problems = [p for p in (_write_text_safely(out_dir / "fmu.log", "\n".join(lines) + "\n"),
                            _write_text_safely(out_dir / "summary.json",
                                               json.dumps(summary, indent=1, default=_jsonable))) if p]
    if problems:
        raise RecordingError(f"the run ended at t = {ex.time:.9g} s with its results in {out_dir}, but "
                             + "; ".join(problems), instance="recording", time=ex.time,
                             results=_paths(rec))
    if pending_signal:      # it came after the last step: the run is complete; obey it now
        signal.raise_signal(pending_signal)
    return RunResult(out_dir, rec.csv_path, rec.mat_path, summary, None, list(ex.columns))


def _paths(rec) -> dict:
    return {"csv": str(rec.csv_path) if rec and rec.csv_path else None,
            "mat": str(rec.mat_path) if rec and rec.mat_path else None}


def _results_of(error, rec) -> None:
    error.results = _paths(rec)


def base_summary(ex: Execution, wall, wall_init, wall_steps, recorder) -> dict:
    """The run's facts for ``summary.json`` (the report adds the physics)."""
    sim = ex.time - ex.start_time
    s = ex.system
    return {
        "status": "ok", "system": s.name, "algorithm": ex.algorithm.name,
        "extrapolation": int(ex.algorithm.extrapolation),
        "macro_step_s": float(s.macro_step), "start_time_s": ex.start_time, "stop_time_s": ex.stop_time,
        "simulated_time_s": sim, "macro_steps": ex.steps_done,
        "recorded_rows": recorder.rows_written if recorder else 0,
        "decimation": recorder.decimation if recorder else None,
        "wall_time_s": wall, "wall_time_initialization_s": wall_init, "wall_time_steps_s": wall_steps,
        # wall time per simulated second: <= 1 is faster than real time
        "real_time_factor": (wall / sim) if wall > 0 and sim > 0 else None,
        "components": {c.name: str(Path(c.source).name) for c in s.components},
        "out_of_process": [c.name for c in s.components if c.name in ex.out_of_process],
        "initialization": ex.init_info,
    }


def write_summary(out_dir: Path, summary: dict) -> None:
    """``out_dir/summary.json`` (numpy numbers and paths as JSON values), whole or not at
    all; raises :class:`RecordingError` naming the file when it cannot be written. Sets
    ``wall_time_total_s`` (:func:`orchestrator.report.total_wall_time`: in ``metro-cosim``,
    the whole command's so far) when the summary has the run's ``wall_time_s``."""
    from ..report import total_wall_time

    total = total_wall_time(summary)
    if total is not None:
        summary["wall_time_total_s"] = total
    problem = _write_text_safely(Path(out_dir) / "summary.json", json.dumps(summary, indent=1, default=_jsonable))
    if problem:
        raise RecordingError(f"{Path(out_dir)}: {problem}", instance="recording")


def finish_with_report(result: RunResult, figures: bool = True) -> RunResult:
    """The report (figures and statistics, ``out_dir/report``) and ``summary.json``. A
    report that cannot be written (a full disk) raises :class:`RecordingError` naming the
    file; the results stay, and ``summary.json`` says ``report_error``. The statistics
    come from the results writer process when it computed them over every recorded row
    (:mod:`orchestrator.results.statistics`), else from the results file;
    ``wall_time_report_s``: the seconds this took (figures included)."""
    if result.mat_path is not None or result.csv_path is not None:
        from ..report import write_report
        from ..results.writer import take_statistics

        t0 = _time.perf_counter()
        stats = None
        for path in (result.mat_path, result.csv_path):
            stats = stats or (take_statistics(path) if path is not None else None)
        if stats is not None and stats.get("rows") != result.summary.get("recorded_rows"):
            stats = None                  # not every row (the writer was replaced): from the file
        try:
            result.summary = write_report(result.mat_path or result.csv_path, result.out_dir / "report",
                                          result.summary, figures=figures, statistics=stats)
            result.summary["wall_time_report_s"] = _time.perf_counter() - t0
        except OSError as exc:
            where = exc.filename or (result.out_dir / "report")
            text = f"cannot write {where}: {_os_error_text(exc)}"
            result.summary["report_error"] = text
            problem = _write_text_safely(result.out_dir / "summary.json",
                                         json.dumps(result.summary, indent=1, default=_jsonable))
            raise RecordingError(f"report: {text} (the results are kept in {result.out_dir})"
                                 + (f"; {problem}" if problem else ""), instance="recording") from None
        result.report_dir = result.out_dir / "report"
    write_summary(result.out_dir, result.summary)
    return result


def run_system(system: System | str | Path, out_dir: str | Path | None = None, *, stop_time: float | None = None,
               macro_step: float | None = None, algorithm: str | None = None, extrapolation: int | None = None,
               decimation: int | None = None, record=None, inputs: dict | None = None,
               progress: bool | None = None, report: bool = True, csv: bool = True, mat: bool = True,
               echo_log=None, fmi_call_logger=None, out_of_process=None, timing: bool | None = None,
               background: bool | None = None, allow_unstable_step: bool = True,
               max_results_bytes: float | None = _MAX_RESULTS_BYTES, checkpoint_every: float | None = None,
               resume: dict | None = None, run_record: dict | None = None) -> RunResult:
    """Run a system (or an SSP file) and write ``results.csv``, ``results.mat``, the report.

    Settings given here override the system's. ``report``: write the figures into
    ``out_dir/report`` (``summary.json`` is always written). ``inputs``: scripted inputs
    (:class:`~orchestrator.master.manipulators.ScriptedInputs`). ``out_of_process``:
    instances to run in their own worker process (``"all"``, names; default: the
    components' ``out_of_process`` flags). ``timing``: the wall time per instance and FMI
    function in ``summary["timing"]``; ``background``: the results written by a writer
    process. With neither ``csv`` nor ``mat``, no results file and no figures.
    Raises :class:`~orchestrator.errors.SystemDefinitionError` before any step for a bad
    system and :class:`SimulationError` when an FMU fails (results so far kept on disk).

    Before the first step (:mod:`orchestrator.master.guards`): results above
    ``max_results_bytes`` (default 2 GB; None: no limit) or the free disk space are
    refused; a stop time that would take a wheel past the track's calculation length is
    refused with the longest possible one; with ``allow_unstable_step=False`` (what
    ``metro-cosim run`` passes without ``--allow-unstable-step``) a macro step above the
    wheel-rail coupling's measured stable range is refused too. The default lets tests and
    studies run any step.

    ``checkpoint_every`` [s of simulated time]: checkpoint the run that often into
    ``out_dir/checkpoints`` (rounded to a multiple of the macro step times the decimation,
    :func:`checkpoint_steps`; every instance in this process), with ``run_record`` in
    ``checkpoints/run.json``. ``resume``: a checkpoint of this same run (``metro-cosim
    resume``, :mod:`orchestrator.resume`): checked against the system before anything is
    touched (:func:`~orchestrator.master.checkpoint.check`), then the results files are cut
    back to it and the run continues from it, in the same folder.
    """
    if not isinstance(system, System):
        system = load_system(system)
    changes = {k: v for k, v in dict(stop_time=stop_time, macro_step=macro_step, algorithm=algorithm,
                                     extrapolation=extrapolation, decimation=decimation).items()
               if v is not None}
    system = system.copy(**changes)
    out_dir = Path(out_dir) if out_dir is not None else Path("out") / system.name
    ex = Execution(system, record=record, inputs=inputs, echo_log=echo_log, fmi_call_logger=fmi_call_logger,
                   out_of_process=out_of_process)
    every = None
    if checkpoint_every is not None:
        from .checkpoint import CheckpointError

        try:
            every = checkpoint_steps(checkpoint_every, system.macro_step, system.decimation)[0]
        except ValueError as exc:
            raise CheckpointError(f"checkpoint_every = {exc}") from None
    check_before_run(ex, csv=csv, mat=mat, allow_unstable_step=allow_unstable_step,
                     max_results_bytes=max_results_bytes, out_dir=out_dir, replaced=RUN_OUTPUTS)
    if resume is not None:
        from ..results.recorder import cut_results
        from .checkpoint import CheckpointError, check

        check(ex, resume)
        try:
            cut_results(out_dir, resume["meta"]["recorder"])
        except (ValueError, OSError) as exc:
            raise CheckpointError(f"{exc}; the results cannot be continued from the checkpoint") from None
    result = run_execution(ex, out_dir, progress=progress, csv=csv, mat=mat, background=background, timing=timing,
                           checkpoint_every=every, resume=resume, run_record=run_record, figures=report)
    if csv or mat:
        return finish_with_report(result, figures=report)
    write_summary(out_dir, result.summary)
    return result


def consistent_start_values(system, rounds: int = 2) -> dict:
    """The values our initialization sets, as start values another master can begin from:
    ``{component: {"parameters": {...}, "start_values": {...}}}`` — the track preload and
    wheel positions, the vehicle's initial rail inputs and, for every other connected
    input, what it receives at the first exchange (the traction's standstill torques for
    the vehicle). Computed on the Jacobi form of ``system`` (third-party masters are
    Jacobi-type); ``rounds`` = 2: the second pass initialises the vehicle (and its probe,
    hence the track preload) with those torques, as a master that exchanges in
    initialization mode (libcosim, ecos) does. Instantiates and initialises, takes no step."""
    jacobi = system.copy(algorithm="jacobi")
    out = {c.name: {"parameters": {}, "start_values": {}} for c in system.components}
    for _ in range(rounds):
        ex = Execution(jacobi)
        try:
            with StopSignals() as stop:          # a signal stops it between two FMI calls
                ex.stop_signals = stop
                ex.initialize()
            set_now = dict(ex.init_values)
            for c in jacobi.connections:
                if (c.end_element, c.end_connector) not in set_now:
                    set_now[(c.end_element, c.end_connector)] = ex.instances[c.start_element].output(c.start_connector)
            kinds = {name: {k: v.causality for k, v in inst.vars.items()} for name, inst in ex.instances.items()}
        finally:
            ex.close()
        for (comp, var), value in set_now.items():
            kind = "parameters" if kinds[comp][var] == "parameter" else "start_values"
            out[comp][kind][var] = float(value)
            c = jacobi.component(comp)
            (c.parameters if kind == "parameters" else c.start_values)[var] = float(value)
    return out


def _jsonable(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(type(x).__name__)
