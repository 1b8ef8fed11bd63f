"""Out-of-process FMU instances: an FMU in its own worker process, driven over a pipe.

The master (:mod:`orchestrator.master`) runs an instance here when it is selected out of
process (``Component.out_of_process``, ``run_system(..., out_of_process={"vehicle"})`` or
``"all"``, ``metro-cosim run --out-of-process NAME[,NAME...]|all``). Why: pythonfmu FMUs
take the host's GIL in every FMI call, so FMUs in one process never step in parallel
(``FMI_NOTES.md``: two FMUs in two processes stepped 1.7-1.8x faster); and an FMU that
crashes (segfault, ``os._exit``, killed) takes only its worker down, not the master.

- :class:`WorkerProcess`: one per component, started as ``python -m orchestrator.worker
  FD_IN FD_OUT`` (``subprocess``, two pipes; the worker's stdout and stderr go to a log
  file). It hosts the component's real instance and its initialization probes, each an
  ordinary :class:`orchestrator.master._Instance` (FMPy ``FMU2Slave``), so the FMI calls
  are the same as in process.
- :class:`RemoteInstance`: the master's proxy, with the interface of ``_Instance``
  (instantiate, setup, set values, enter/exit initialization mode, set inputs, doStep, get
  outputs, free; ``out``, ``prev``, ``inp`` arrays), plus :meth:`RemoteInstance.exchange_send`
  / :meth:`RemoteInstance.exchange_recv`: one message "set inputs, doStep, get outputs" and
  one reply per macro step. With Jacobi the master sends every worker its step before it
  collects any reply, so the workers step concurrently.

Messages (one ``multiprocessing.connection`` frame each; the first byte is the kind):
``X`` + ``<I d d>`` (instance, t, h) + the inputs as float64 (master -> worker, the step);
``C`` + pickle ``(op, instance, args)`` (master -> worker, any other call); replies ``O`` +
the outputs as float64, ``R`` + pickle (result) or ``E`` + pickle ``(what, status, type,
text)`` (a failed call: the master raises the error it would raise in process, with the
same text). Before its reply the worker forwards every message the FMU logs (``L``) and,
when asked, every FMI call-log line (``F``), as they happen: what an FMU logged before it
crashed reaches the master.

A worker that dies is detected by the end of its pipe (EOF, broken pipe) and reported with
its exit code or signal (:class:`WorkerDied`); the master names the instance, stops, keeps
the results recorded so far and copies the worker's output next to them. When the master
process ends, its workers read EOF and exit; a worker left running by a master that was
never closed is killed when its :class:`WorkerProcess` is garbage collected or at exit.
"""
from __future__ import annotations

import os
import pickle
import signal
import struct
import subprocess
import sys
import weakref
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

__all__ = ["WorkerProcess", "RemoteInstance", "RemoteCallError", "WorkerDied", "serve"]

_X, _C, _O, _R, _E, _L, _F = b"X", b"C", b"O", b"R", b"E", b"L", b"F"
_HDR = struct.Struct("<Idd")          # instance id, t, h
_PICKLE = pickle.HIGHEST_PROTOCOL
#: seconds a worker gets to finish its pending replies and exit at close before it is killed
CLOSE_TIMEOUT = 10.0


class RemoteCallError(Exception):
    """A call failed inside a worker. ``str()`` is the text of the exception the call raised
    there (e.g. FMPy's ``fmi2DoStep failed with status 4 (fatal).``), ``status`` its FMI
    status when it had one, ``what`` the FMI function of a step message that failed."""

    def __init__(self, text: str, status: int | None = None, what: str | None = None,
                 type_name: str | None = None):
        super().__init__(text)
        if status is not None:
            self.status = status
        self.what = what
        self.type_name = type_name


def describe_exit(returncode: int | None) -> str:
    """'exited with code 3', 'was killed by signal 9 (SIGKILL)'."""
    if returncode is None:
        return "closed its pipe"
    if returncode < 0:
        try:
            name = signal.Signals(-returncode).name
        except ValueError:
            name = "unknown signal"
        return f"was killed by signal {-returncode} ({name})"
    return f"exited with code {returncode}"


class WorkerDied(Exception):
    """The worker process of an instance ended while the master needed it."""

    status = 4   # like fmi2Fatal: no further call to any instance in that worker

    def __init__(self, name: str, pid: int, returncode: int | None, log_path: Path | None = None):
        self.name, self.pid, self.returncode, self.log_path = name, pid, returncode, log_path
        tail = _last_line(log_path)
        super().__init__(f"its worker process (pid {pid}) {describe_exit(returncode)}"
                         + (f" (last output: {tail})" if tail else ""))


def _last_line(path: Path | None, limit: int = 200) -> str:
    if path is None:
        return ""
    try:
        with open(path, "rb") as f:
            f.seek(0, 2)
            f.seek(max(0, f.tell() - 4096))
            lines = [ln.strip() for ln in f.read().decode("utf-8", "replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    if not lines:
        return ""
    fatal = [ln for ln in lines if ln.startswith("Fatal Python error")]   # faulthandler's dump
    useful = [ln for ln in lines if not ln.startswith(("Extension modules", "File ", "Current thread",
                                                       "Thread 0x", "Stack (most recent"))]
    return (fatal or useful or lines)[-1][:limit]


def reap(proc: subprocess.Popen, conns: list, timeout: float | None = None) -> None:
    """Finalizer of a child process (an FMU worker, the results writer): close the pipes,
    wait ``timeout`` s (default CLOSE_TIMEOUT) for it to exit, then kill it."""
    for c in conns:
        try:
            c.close()
        except OSError:
            pass
    if proc.poll() is None:
        try:
            proc.wait(timeout=CLOSE_TIMEOUT if timeout is None else timeout)   # EOF on its pipe: it exits
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class WorkerProcess:
    """One worker process (``python -m orchestrator.worker``) and its two pipes.

    ``logbook``: the master's ``_Logbook`` (receives the FMU messages the worker forwards);
    ``fmi_call_logger(instance, message)``: receives the FMI call-log lines;
    ``log_path``: file for the worker's stdout and stderr (default: discarded).
    """

    def __init__(self, name: str, logbook, *, fmi_call_logger=None, log_path: str | Path | None = None):
        self.name = name
        self.logbook = logbook
        self.fmi_call_logger = fmi_call_logger
        self.log_path = Path(log_path) if log_path else None
        self.pending = 0            # replies not yet read
        self._died: WorkerDied | None = None
        self._next_iid = 0
        self.md_sent: set[str] = set()
        r1, w1 = os.pipe()          # master -> worker
        r2, w2 = os.pipe()          # worker -> master
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parent.parent)
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        out = open(self.log_path, "wb") if self.log_path else subprocess.DEVNULL
        try:
            self.proc = subprocess.Popen([sys.executable, "-m", "orchestrator.worker", str(r1), str(w2)],
                                         pass_fds=(r1, w2), stdin=subprocess.DEVNULL, stdout=out,
                                         stderr=subprocess.STDOUT, env=env, close_fds=True)
        except BaseException:
            os.close(w1)
            os.close(r2)
            raise
        finally:
            os.close(r1)            # the worker's ends: only the worker holds them now
            os.close(w2)
            if out is not subprocess.DEVNULL:
                out.close()
        self._tx = Connection(w1, readable=False)
        self._rx = Connection(r2, writable=False)
        self._finalizer = weakref.finalize(self, reap, self.proc, [self._tx, self._rx])

    @property
    def pid(self) -> int:
        return self.proc.pid

    @property
    def alive(self) -> bool:
        return self._died is None and self.proc.poll() is None

    def new_iid(self) -> int:
        self._next_iid += 1
        return self._next_iid

    # -- frames ---------------------------------------------------------------------------
    def died(self) -> WorkerDied:
        """The :class:`WorkerDied` error for this worker (waits for its exit code)."""
        if self._died is None:
            try:
                rc = self.proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:     # pipe gone but the process hangs on
                self.proc.kill()
                self.proc.wait()
                rc = None
            self._died = WorkerDied(self.name, self.proc.pid, rc, self.log_path)
            self._finalizer()
        return WorkerDied(self.name, self.proc.pid, self._died.returncode, self.log_path)

    def send(self, frame: bytes) -> None:
        """Send one request (after reading any reply still pending)."""
        if self._died is not None:
            raise self.died()
        if self.pending:
            self.drain()
        try:
            self._tx.send_bytes(frame)
        except (OSError, ValueError):
            raise self.died() from None
        self.pending += 1

    def recv(self) -> tuple[bytes, bytes]:
        """The next reply ``(kind, frame)``; forwards log frames on the way."""
        if self._died is not None:
            raise self.died()
        rx = self._rx
        while True:
            try:
                msg = rx.recv_bytes()
            except (EOFError, OSError, ValueError):
                raise self.died() from None
            kind = msg[:1]
            if kind == _L:
                self.logbook.add(*pickle.loads(msg[1:]))
                continue
            if kind == _F:
                if self.fmi_call_logger is not None:
                    self.fmi_call_logger(*pickle.loads(msg[1:]))
                continue
            self.pending -= 1
            return kind, msg

    def drain(self, timeout: float | None = None) -> bool:
        """Read and drop the pending replies (of requests whose outcome no longer matters,
        e.g. the other workers' steps after a failure). False on timeout."""
        while self.pending:
            if timeout is not None and not self._rx.poll(timeout):
                return False
            self.recv()
        return True

    def call(self, op: str, iid: int, *args):
        """One call and its reply: the result, an outputs array, or :class:`RemoteCallError`."""
        self.send(_C + pickle.dumps((op, iid, args), _PICKLE))
        return self.reply()

    def reply(self):
        kind, msg = self.recv()
        if kind == _O:
            return np.frombuffer(msg, dtype=np.float64, offset=1)
        if kind == _R:
            return pickle.loads(msg[1:])
        if kind == _E:
            what, status, type_name, text = pickle.loads(msg[1:])
            raise RemoteCallError(text, status, what, type_name)
        raise RuntimeError(f"{self.name}: unexpected reply {kind!r} from the worker process")

    def close(self, timeout: float = CLOSE_TIMEOUT) -> int | None:
        """Let the worker free its instances and exit; a worker that does not answer within
        ``timeout`` (stuck in a step) is killed. Returns its exit code."""
        if self._died is None and self.proc.poll() is None:
            answered = False
            try:
                answered = self.drain(timeout)
                if answered:
                    self._tx.send_bytes(_C + pickle.dumps(("quit", 0, ()), _PICKLE))
            except (OSError, ValueError, EOFError, WorkerDied, RemoteCallError):
                pass
            try:
                self._tx.close()   # EOF: a worker waiting for a request exits
            except OSError:
                pass
            try:
                self.proc.wait(timeout=timeout if answered else 1.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self._finalizer()      # closes the pipes, reaps the process
        return self.proc.returncode


class RemoteInstance:
    """An FMU instance in a :class:`WorkerProcess`, with the interface of
    ``orchestrator.master._Instance``."""

    remote = True

    def __init__(self, worker: WorkerProcess, comp, md, unzip_dir: str, instance_name: str | None = None):
        self.worker = worker
        self.iid = worker.new_iid()
        self.name = comp.name
        self.instance_name = instance_name or comp.name
        self.comp = comp
        self.md = md
        self.vars = {v.name: v for v in md.modelVariables}
        self.logbook = worker.logbook
        self.state = "loaded"
        self.out_names = [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
        self.out_index = {n: i for i, n in enumerate(self.out_names)}
        self.n_out = len(self.out_names)
        self.out = np.zeros(self.n_out)
        self.prev = np.zeros(self.n_out)
        self.in_names: list[str] = []
        self.inp = np.zeros(0)
        self.n_in = 0
        self.links: list = []
        self.driven: list = []
        md_bytes = None
        if unzip_dir not in worker.md_sent:
            md_bytes = pickle.dumps(md, _PICKLE)
        worker.call("new", self.iid, comp.name, self.instance_name, unzip_dir, md_bytes,
                    worker.fmi_call_logger is not None)
        worker.md_sent.add(unzip_dir)

    def _call(self, op: str, *args):
        return self.worker.call(op, self.iid, *args)

    # -- FMI calls (same names and effects as _Instance) ------------------------------------
    def instantiate_begin(self) -> None:
        """Start fmi2Instantiate (the master starts all workers' before it waits for one:
        the FMUs' Python loads in parallel); :meth:`instantiate` then waits for it."""
        self.worker.send(_C + pickle.dumps(("instantiate", self.iid, ()), _PICKLE))
        self._instantiating = True

    def instantiate(self, callbacks=None) -> None:
        if getattr(self, "_instantiating", False):
            self._instantiating = False
            self.worker.reply()
        else:
            self._call("instantiate")      # with the worker's own logger callback
        self.state = "instantiated"

    def setup_experiment(self, start_time: float, stop_time: float) -> None:
        self._call("setup_experiment", float(start_time), float(stop_time))

    def enter_initialization_mode(self) -> None:
        self._call("enter_initialization_mode")
        self.state = "initializing"

    def exit_initialization_mode(self) -> None:
        self._call("exit_initialization_mode")
        self.state = "initialized"

    def set_values(self, values: dict) -> None:
        self._call("set_values", dict(values))

    def prepare_inputs(self, names: list[str], starts: list[float]) -> None:
        self._call("prepare_inputs", list(names), [float(x) for x in starts])
        self.in_names = list(names)
        self.inp = np.array(starts, dtype=np.float64).reshape(-1)
        self.n_in = len(names)

    def push_inputs(self) -> None:
        self._call("push_inputs", self.inp.tobytes())

    def pull_outputs(self) -> None:
        out = self._call("pull_outputs")
        if self.n_out:
            self.out[:] = out

    def do_step(self, t: float, h: float) -> None:
        self._call("do_step", float(t), float(h))

    def exchange_send(self, t: float, h: float) -> None:
        """Start a macro step in the worker: set the inputs, doStep(t, h), get the outputs."""
        self.worker.send(_X + _HDR.pack(self.iid, t, h) + self.inp.tobytes())

    def exchange_recv(self) -> None:
        """Wait for the step started by :meth:`exchange_send`; the outputs land in ``out``."""
        out = self.worker.reply()
        if self.n_out:
            self.out[:] = out

    def exchange(self, t: float, h: float) -> None:
        self.exchange_send(t, h)
        self.exchange_recv()

    def output(self, name: str) -> float:
        return float(self.out[self.out_index[name]])

    def free(self) -> None:
        if self.state in ("failed", "freed", "loaded"):
            return
        if not self.worker.alive:
            self.state = "failed"
            return
        if self.worker.pending:          # the worker still owes a reply (stuck): close() ends it
            self.state = "freed"
            return
        try:
            self._call("free")
        except Exception:
            pass
        self.state = "freed"


# ----------------------------------------------------------------------------------------
# the worker side
def serve(fd_in: int, fd_out: int) -> None:
    """The worker's loop: serve the master's calls until ``quit`` or EOF, free, exit."""
    import faulthandler

    signal.signal(signal.SIGINT, signal.SIG_IGN)     # Ctrl-C is the master's to handle
    faulthandler.enable()                             # a crash dumps the stack into the log
    rx = Connection(fd_in, writable=False)
    tx = Connection(fd_out, readable=False)

    from .master import _Instance, _Logbook
    from .system import Component

    class _ForwardingLogbook(_Logbook):
        def add(self, name, status, category, text):
            tx.send_bytes(_L + pickle.dumps((name, int(status), category, text), _PICKLE))

    logbook = _ForwardingLogbook()

    def call_logger(instance, message):
        tx.send_bytes(_F + pickle.dumps((instance, message), _PICKLE))

    instances: dict[int, _Instance] = {}
    mds: dict[str, object] = {}

    def error(inst, what, exc) -> None:
        status = getattr(exc, "status", None)
        if inst is not None and (status if status is not None else 4) >= 4:
            inst.state = "failed"          # fatal: FMI forbids any further call
        tx.send_bytes(_E + pickle.dumps((what, status, type(exc).__name__, str(exc)), _PICKLE))

    float64 = np.float64
    off = 1 + _HDR.size
    while True:
        try:
            msg = rx.recv_bytes()
        except (EOFError, OSError):
            break
        if msg[:1] == _X:
            iid, t, h = _HDR.unpack_from(msg, 1)
            inst = instances[iid]
            what = "fmi2SetReal"
            try:
                if inst.n_in:
                    inst.inp[:] = np.frombuffer(msg, dtype=float64, count=inst.n_in, offset=off)
                inst.push_inputs()
                what = "fmi2DoStep"
                inst.do_step(t, h)
                what = "fmi2GetReal"
                inst.pull_outputs()
            except Exception as exc:
                error(inst, what, exc)
                continue
            tx.send_bytes(_O + inst.out.tobytes())
            continue
        op, iid, args = pickle.loads(msg[1:])
        if op == "quit":
            break
        inst = instances.get(iid)
        try:
            if op == "new":
                comp_name, instance_name, unzip_dir, md_bytes, call_log = args
                if md_bytes is not None:
                    mds[unzip_dir] = pickle.loads(md_bytes)
                instances[iid] = _Instance(Component(comp_name, ""), mds[unzip_dir], unzip_dir, logbook,
                                           instance_name, call_logger if call_log else None)
                result = None
            elif op == "instantiate":
                result = inst.instantiate(logbook.callbacks)
            elif op == "push_inputs":
                if inst.n_in:
                    inst.inp[:] = np.frombuffer(args[0], dtype=float64, count=inst.n_in)
                result = inst.push_inputs()
            elif op == "pull_outputs":
                inst.pull_outputs()
                tx.send_bytes(_O + inst.out.tobytes())
                continue
            elif op in ("setup_experiment", "set_values", "enter_initialization_mode",
                        "exit_initialization_mode", "prepare_inputs", "do_step", "free"):
                result = getattr(inst, op)(*args)
            else:
                raise ValueError(f"unknown worker call {op!r}")
        except Exception as exc:
            error(inst, None, exc)
            continue
        tx.send_bytes(_R + pickle.dumps(result, _PICKLE))
    for inst in instances.values():
        try:
            inst.free()
        except Exception:
            pass
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        # no interpreter teardown: FMU libraries and their Python objects may not survive it
        os._exit(0)


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        sys.stderr.write("usage: python -m orchestrator.worker FD_IN FD_OUT (started by the master)\n")
        sys.exit(2)
    serve(int(argv[0]), int(argv[1]))


if __name__ == "__main__":
    main()
