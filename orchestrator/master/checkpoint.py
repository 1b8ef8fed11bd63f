"""Checkpoints of an execution: everything needed to continue it from a macro step.

A checkpoint holds every instance's serialized FMU state (fmi2SerializeFMUstate), the
master's state (time, steps done, the step grid's origin, the output array, the
algorithm's extrapolation history: the outputs at t_n-1, the step ratio and whether there
is a previous step) and, when given, the recorder's position. :func:`capture` takes it
from an :class:`~orchestrator.master.execution.Execution` between two macro steps,
:func:`restore` puts it into another execution of the same system, initialised, which then
continues (:meth:`Execution.simulate` goes on from ``steps_done``) with results equal to
the bit to the uninterrupted run's.

On disk (:func:`write`, :func:`read`) a checkpoint is one ``.npz`` file (numpy arrays and a
JSON text, read with ``allow_pickle=False``: a checkpoint file cannot run code), written
atomically: to a temporary name in the same folder, flushed and fsync'ed, renamed over the
old one, the folder fsync'ed.

Out-of-process instances are checkpointed in their worker processes (the state travels
as the reply to one call, :meth:`~orchestrator.master.remote.RemoteInstance.serialize_state`).

A run (:func:`~orchestrator.master.run_execution` with ``checkpoint_every``) checkpoints
itself with a :class:`CheckpointObserver` into ``OUT/checkpoints/`` (:data:`FOLDER`):
``checkpoint_<steps>.npz``, the last :data:`KEEP` kept, each taken after a recorded step,
once the results files hold every row up to it (the recorder's :meth:`position
<orchestrator.results.ResultRecorder.position>`: rows, bytes, the MAT layout, fsync'ed
first). ``OUT/checkpoints/run.json`` (:data:`RUN_FILE`) holds what rebuilds the run (the
command's resolved options); while the run is on, its process holds an exclusive ``flock``
on that file (:func:`hold_run_lock`), which the kernel releases however the process ends.
:func:`latest` finds the newest checkpoint that reads, :class:`ResumedResults` continues
the results files of a checkpoint (``metro-cosim resume``, :mod:`orchestrator.resume`).
"""
from __future__ import annotations

import json
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from ..errors import SystemDefinitionError

__all__ = ["CheckpointError", "FORMAT", "FOLDER", "RUN_FILE", "KEEP", "capture", "check", "restore", "write",
           "read", "latest", "write_run_record", "read_run_record", "hold_run_lock", "CheckpointObserver",
           "ResumedResults"]

#: version of the checkpoint layout
FORMAT = 1
#: the folder of a run's checkpoints, in its output folder
FOLDER = "checkpoints"
#: the file in :data:`FOLDER` that holds what rebuilds the run
RUN_FILE = "run.json"
#: checkpoints kept: the newest and the one before (if the newest cannot be read, the
#: run resumes from the one before)
KEEP = 2


class CheckpointError(SystemDefinitionError):
    """A checkpoint that cannot be taken, written, read or restored (the message says why)."""


def capture(execution, recorder_position: dict | None = None) -> dict:
    """The execution's checkpoint now (between two macro steps)."""
    fmus, guids = {}, {}
    for name, inst in execution.instances.items():
        if not execution.mds[name].coSimulation.canSerializeFMUstate:
            raise CheckpointError(f"checkpoint: instance '{name}' cannot serialize its FMU state "
                                  f"(canSerializeFMUstate is false in its modelDescription.xml)")
        fmus[name] = np.frombuffer(inst.serialize_state(), dtype=np.uint8)
        guids[name] = execution.mds[name].guid
    alg = execution.algorithm
    origin, k = execution._step_origin
    meta = {"format": FORMAT, "system": execution.system.name, "time": float(execution.time).hex(),
            "steps_done": int(execution.steps_done), "step_origin": [float(origin).hex(), int(k)],
            "algorithm": alg.name, "extrapolation": int(alg.extrapolation), "ratio": float(alg.ratio).hex(),
            "have_previous": bool(alg.have_previous),
            "h_previous": float(getattr(alg, "h_previous", 0.0)).hex(), "guids": guids,
            "start_time": float(execution.start_time).hex(), "stop_time": float(execution.stop_time).hex(),
            "macro_step": float(execution.grid.step).hex(), "columns": len(execution.columns),
            "recorder": recorder_position or {}}
    return {"meta": meta, "outputs": np.array(execution.outputs), "previous": np.array(alg.previous),
            "fmus": fmus}


def check(execution, checkpoint: dict) -> None:
    """Refuse (:class:`CheckpointError`, saying why) a checkpoint that ``execution`` cannot
    continue: another format, algorithm, set of instances, FMU build (GUID), step grid or
    set of recorded columns. Needs only the model descriptions: call it before the
    instances are loaded."""
    meta = checkpoint["meta"]
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint: format {meta.get('format')!r}, this version reads format {FORMAT}")
    alg = execution.algorithm
    if meta["algorithm"] != alg.name or meta["extrapolation"] != alg.extrapolation:
        raise CheckpointError(f"checkpoint: taken with algorithm {meta['algorithm']} extrapolation "
                              f"{meta['extrapolation']}, this run uses {alg.name} extrapolation {alg.extrapolation}")
    names = {c.name for c in execution.system.components}
    if set(meta["guids"]) != names:
        raise CheckpointError(f"checkpoint: instances {sorted(meta['guids'])}, this run has {sorted(names)}")
    for name, guid in meta["guids"].items():
        if execution.mds[name].guid != guid:
            raise CheckpointError(f"checkpoint: instance '{name}' was of the FMU with GUID '{guid}', this run's "
                                  f"is '{execution.mds[name].guid}' (another build)")
    for key, now, what in (("start_time", execution.start_time, "start time"),
                           ("stop_time", execution.stop_time, "stop time"),
                           ("macro_step", execution.grid.step, "macro step")):
        if key in meta and float.fromhex(meta[key]) != float(now):
            raise CheckpointError(f"checkpoint: taken with {what} {float.fromhex(meta[key])!r} s, this run's is "
                                  f"{float(now)!r} s")
    if "columns" in meta and meta["columns"] != len(execution.columns):
        raise CheckpointError(f"checkpoint: taken recording {meta['columns']} columns, this run records "
                              f"{len(execution.columns)}")


def restore(execution, checkpoint: dict) -> None:
    """Put ``checkpoint`` into ``execution`` (of the same system, initialised; :func:`check`
    first)."""
    check(execution, checkpoint)
    meta = checkpoint["meta"]
    alg = execution.algorithm
    outputs, previous = checkpoint["outputs"], checkpoint["previous"]
    if outputs.shape != execution.outputs.shape or previous.shape != alg.previous.shape:
        raise CheckpointError(f"checkpoint: {outputs.size} outputs, this run has {execution.outputs.size}")
    for name, inst in execution.instances.items():
        inst.restore_state(checkpoint["fmus"][name].tobytes())
    execution.outputs[:] = outputs
    alg.previous[:] = previous
    alg.ratio = float.fromhex(meta["ratio"])
    alg.have_previous = bool(meta["have_previous"])
    alg.h_previous = float.fromhex(meta["h_previous"])
    execution.time = float.fromhex(meta["time"])
    execution.steps_done = int(meta["steps_done"])
    execution._step_origin = (float.fromhex(meta["step_origin"][0]), int(meta["step_origin"][1]))


def write(path: str | Path, checkpoint: dict) -> Path:
    """Write ``checkpoint`` to ``path`` atomically (temporary name, fsync, rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {"meta": np.array(json.dumps(checkpoint["meta"], sort_keys=True)),
              "outputs": checkpoint["outputs"], "previous": checkpoint["previous"]}
    for name, data in checkpoint["fmus"].items():
        arrays[f"fmu/{name}"] = data
    _write_atomically(path, lambda f: np.savez(f, **arrays))
    return path


def read(path: str | Path) -> dict:
    """A checkpoint written by :func:`write`."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            if f.read(4) != b"PK\x03\x04":
                raise ValueError("not an .npz file: it does not start with a zip header")
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            fmus = {k.split("/", 1)[1]: np.array(z[k]) for k in z.files if k.startswith("fmu/")}
            return {"meta": meta, "outputs": np.array(z["outputs"]), "previous": np.array(z["previous"]),
                    "fmus": fmus}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise CheckpointError(f"checkpoint {path}: cannot be read ({exc})") from None


# -- a run's checkpoints ----------------------------------------------------------------------
def checkpoint_name(steps: int) -> str:
    """The file name of the checkpoint after ``steps`` macro steps."""
    return f"checkpoint_{int(steps):09d}.npz"


def _listed(out_dir: Path) -> list[Path]:
    """The checkpoint files in ``out_dir/checkpoints``, newest (most steps) first."""
    folder = Path(out_dir) / FOLDER
    found = []
    for p in folder.glob("checkpoint_*.npz"):
        digits = p.stem.split("_", 1)[1]
        if digits.isdigit():
            found.append((int(digits), p))
    return [p for _, p in sorted(found, reverse=True)]


def latest(out_dir: str | Path) -> tuple[Path, dict, list[str]]:
    """The newest checkpoint of the run in ``out_dir`` that reads: (its path, the
    checkpoint, the reasons the newer ones were skipped). Raises :class:`CheckpointError`
    when there is none, or none that reads (naming each and why)."""
    out_dir = Path(out_dir)
    files = _listed(out_dir)
    if not files:
        raise CheckpointError(f"{out_dir}: no checkpoint to resume from (no {FOLDER}/checkpoint_*.npz; the run "
                              f"was started without --checkpoint-every, or was stopped before its first checkpoint)")
    skipped = []
    for p in files:
        try:
            c = read(p)
            meta = c["meta"]
            if meta.get("format") != FORMAT:
                raise CheckpointError(f"checkpoint {p}: format {meta.get('format')!r}, this version reads format "
                                      f"{FORMAT}")
            if not meta.get("recorder") or set(c["fmus"]) != set(meta.get("guids", {})):
                raise CheckpointError(f"checkpoint {p}: incomplete (no recorder position or FMU state missing)")
            return p, c, skipped
        except CheckpointError as exc:
            skipped.append(str(exc))
    raise CheckpointError(f"{out_dir}: no checkpoint can be read: " + "; ".join(skipped))


def _write_atomically(path: Path, fill) -> None:
    """Write ``path`` whole or not at all: ``fill(f)`` writes into a temporary file in the
    same folder, which is flushed, fsync'ed and renamed over ``path``; the folder is then
    fsync'ed (the rename survives a crash of the machine)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            fill(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    try:
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


def write_run_record(out_dir: str | Path, record: dict) -> Path:
    """``out_dir/checkpoints/run.json``: ``record`` (what rebuilds the run), written atomically."""
    path = Path(out_dir) / FOLDER / RUN_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    text = (json.dumps(record, indent=1, sort_keys=True) + "\n").encode()
    _write_atomically(path, lambda f: f.write(text))
    return path


def read_run_record(out_dir: str | Path) -> dict:
    """What :func:`write_run_record` wrote; :class:`CheckpointError` when missing or unreadable."""
    path = Path(out_dir) / FOLDER / RUN_FILE
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{path} is missing: the run cannot be rebuilt (was it started by "
                              f"'metro-cosim run --checkpoint-every'?)") from None
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"{path} cannot be read ({exc})") from None


class RunLock:
    """The exclusive ``flock`` a run holds on its ``checkpoints/run.json`` while it runs."""

    def __init__(self, fd: int):
        self.fd = fd

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)          # closing releases the lock
            self.fd = None


def hold_run_lock(out_dir: str | Path) -> RunLock:
    """Take the run's lock on ``out_dir/checkpoints/run.json``; :class:`CheckpointError`
    when another process holds it (the run is still going)."""
    import fcntl

    path = Path(out_dir) / FOLDER / RUN_FILE
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise CheckpointError(f"{path} cannot be opened ({exc})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise CheckpointError(f"{Path(out_dir)}: the run there is still going (another process holds the lock on "
                              f"{path}); stop it first") from None
    return RunLock(fd)


from .observers import Observer as _Observer, ResultsObserver as _ResultsObserver  # noqa: E402


class CheckpointObserver(_Observer):
    """Checkpoints the execution into ``out_dir/checkpoints`` after every ``every``-th macro
    step (a multiple of the recording's decimation, so that the step's row is recorded),
    but not after the last. The FMU states are captured at that step and the rows up to it
    handed to the files (``results``: the run's
    :class:`~orchestrator.master.observers.ResultsObserver`); the checkpoint file is written
    once the files hold those rows (the recorder's position, fsync'ed: at once in this
    process; with the writer process, at a later step, checked every :attr:`POLL` steps,
    so that the run does not wait for the writer), atomically, the older ones beyond
    :data:`KEEP` removed. ``written``: how many, ``last``: (steps, time [s]) of the
    newest, ``seconds``: wall time spent."""

    #: steps between two looks at whether the writer has written a pending checkpoint's rows
    POLL = 64

    def __init__(self, out_dir: str | Path, results, every: int):
        if int(every) < 1 or int(every) % results.decimation:
            raise CheckpointError(f"checkpoint every {every} steps: must be a multiple of the decimation "
                                  f"{results.decimation}")
        self.folder = Path(out_dir) / FOLDER
        self.results = results
        self.every = int(every)
        self.written = 0
        self.last = None
        self.seconds = 0.0
        self._ex = None
        self._pending = None          # (steps, time, checkpoint, the recorder's position request)

    def started(self, execution) -> None:
        self._ex = execution
        self._n_steps = execution.grid.n_steps
        self.folder.mkdir(parents=True, exist_ok=True)

    def stepped(self, time: float, steps: int) -> None:
        pending = self._pending
        if pending is not None and not (steps - pending[0]) % self.POLL:
            self._write_pending(wait=False)
        if steps % self.every or steps >= self._n_steps:
            return
        import time as _time

        t0 = _time.perf_counter()
        if self._pending is not None:          # the writer is a whole interval behind
            self._write_pending(wait=True)
        want = self.results.recorder.request_position()
        self._pending = (steps, time, capture(self._ex), want)
        self.seconds += _time.perf_counter() - t0
        self._write_pending(wait=False)

    def _write_pending(self, wait: bool) -> None:
        import time as _time

        t0 = _time.perf_counter()
        steps, time, checkpoint, want = self._pending
        position = self.results.recorder.ready_position(want, wait=wait)
        if position is None:
            return
        self._pending = None
        checkpoint["meta"]["recorder"] = position
        path = self.folder / checkpoint_name(steps)
        try:
            write(path, checkpoint)
        except OSError as exc:
            from ..errors import RecordingError
            from ..results.recorder import os_error_text

            raise RecordingError(f"checkpoint: cannot write {path}: {os_error_text(exc)}", instance="recording",
                                 time=time) from None
        for old in _listed(self.folder.parent)[KEEP:]:
            try:
                old.unlink()
            except OSError:
                pass
        self.written += 1
        self.last = (steps, time)
        self.seconds += _time.perf_counter() - t0


class ResumedResults(_ResultsObserver):
    """A :class:`~orchestrator.master.observers.ResultsObserver` that continues the results
    files a checkpoint's recorder ``position`` describes (cut back to it beforehand,
    :func:`orchestrator.results.recorder.cut_results`) instead of making new ones, and
    records nothing at the start (the checkpoint's row is the files' last)."""

    def __init__(self, out_dir, position: dict, **options):
        super().__init__(out_dir, **options)
        self.position = position

    def started(self, execution) -> None:
        from ..results import ResultRecorder

        writer, self._writer = self._writer, None
        self.recorder = ResultRecorder(self.out_dir, execution.columns, None, self.decimation, csv=self.csv,
                                       mat=self.mat, start_time=execution.start_time, background=self.background,
                                       writer=writer, resume=self.position)
        self._last = execution.grid.n_steps
        self._row = execution.row
        self._buf = np.empty(len(execution.columns))
