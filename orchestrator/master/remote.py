"""Out-of-process FMU instances: an FMU in its own worker process, driven over a pipe,
its inputs and outputs exchanged in shared memory.

The execution runs an instance here when it is selected out of process
(``Component.out_of_process``, ``run_system(..., out_of_process={"vehicle"})`` or ``"all"``,
``metro-cosim run --out-of-process NAME[,NAME...]|all``). Why: pythonfmu FMUs take the
host's GIL in every FMI call, so FMUs in one process never step in parallel (two FMUs in
two processes step 1.7-1.8x faster than in one); and an FMU that crashes (segfault,
``os._exit``, killed) takes only its worker down, not the master.

- :class:`WorkerProcess`: one per component, started as ``python -m
  orchestrator.master.remote FD_IN FD_OUT FD_SHM`` (``subprocess``, two pipes and a shared
  memory file: a Linux ``memfd``, elsewhere an unlinked temporary file; the worker's stdout
  and stderr go to a log file). It hosts the component's real instance and its
  initialization probes, each an ordinary
  :class:`~orchestrator.master.instances.LocalInstance`, so the FMI calls are the same as
  in process.
- :class:`RemoteInstance`: the master's proxy, with the interface of ``LocalInstance``
  (instantiate, setup, set values, enter/exit initialization mode, set inputs, doStep, get
  outputs, free; ``out``, ``inp`` arrays). Its :meth:`RemoteInstance.port` gives the
  instance a slot in the worker's shared memory: ``t``, ``h``, the inputs and the outputs
  as float64. The master's ``inp`` is the slot's input array itself (the algorithm gathers
  into it); in the worker the slot is the instance's fmi2SetReal / fmi2GetReal buffer and
  its ``t``, ``h`` the fmi2DoStep arguments (the worker's ``LocalInstance.port``). A macro
  step is then one byte each way: ``step()`` writes ``t``, ``h`` and sends the slot's
  number, the worker calls fmi2SetReal, fmi2DoStep, fmi2GetReal and answers ``s``;
  ``pull()`` waits for that byte and copies the outputs out. With Jacobi every worker gets
  its byte before any reply is read, so the workers step concurrently; with Gauss-Seidel
  the workers of one wave do (instances that take no input from each other). Blocking reads of
  a pipe are the synchronisation: nothing spins, and a worker that dies ends its pipe.

Every other message is a frame, one kind byte, a ``<I`` length and the payload: ``C`` +
pickle ``(op, instance, args)`` (master -> worker, any other call); replies ``O`` + the
outputs as float64, ``R`` + pickle (result) or ``E`` + pickle ``(what, status, type,
text)`` (a failed call or step: the master raises the error it would raise in process,
with the same text). Before its reply the worker forwards every message the FMU logs
(``L``), when asked every FMI call-log line (``F``), and the FMUs' progress lines on
stderr (``P``: "metro-cosim: compiling the vehicle kernels ...", printed by the master), as
they happen: what an FMU logged before it crashed reaches the master.

A worker that dies is detected by the end of its pipe (EOF, broken pipe) and reported with
its exit code or signal (:class:`WorkerDied`); the execution names the instance, stops, keeps
the results recorded so far and copies the worker's output next to them. When the master
process ends, its workers read EOF and exit; a worker left running by a master that was
never closed is killed when its :class:`WorkerProcess` is garbage collected or at exit.
"""
from __future__ import annotations

import ctypes
import mmap
import os
import pickle
import select
import signal
import struct
import subprocess
import sys
import tempfile
import weakref
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

from ..processes import CLOSE_TIMEOUT, child_env, describe_exit, last_line, reap, wait_exit
from .instances import Port

__all__ = ["WorkerProcess", "RemoteInstance", "RemoteCallError", "WorkerDied", "serve"]

_C, _O, _R, _E, _L, _F, _P = b"C", b"O", b"R", b"E", b"L", b"F", b"P"
_STEPPED = b"s"                       # the reply to a step: the outputs are in the slot
_MAX_SLOTS = 32                       # step requests are the bytes 0..31 (the slot number)
_LEN = struct.Struct("<I")            # a frame's payload length
_PICKLE = pickle.HIGHEST_PROTOCOL
_SLOT_ALIGN = 64                      # bytes: every slot starts on its own cache line


class RemoteCallError(Exception):
    """A call failed inside a worker. ``str()`` is the text of the exception the call raised
    there (e.g. FMPy's ``fmi2DoStep failed with status 4 (fatal).``), ``status`` its FMI
    status when it had one, ``what`` the FMI function of a step that failed."""

    def __init__(self, text: str, status: int | None = None, what: str | None = None,
                 type_name: str | None = None):
        super().__init__(text)
        if status is not None:
            self.status = status
        self.what = what
        self.type_name = type_name


class WorkerDied(Exception):
    """The worker process of an instance ended while the master needed it."""

    status = 4   # like fmi2Fatal: no further call to any instance in that worker

    def __init__(self, name: str, pid: int, returncode: int | None, log_path: Path | None = None):
        self.name, self.pid, self.returncode, self.log_path = name, pid, returncode, log_path
        tail = last_line(log_path)
        super().__init__(f"its worker process (pid {pid}) {describe_exit(returncode)}"
                         + (f" (last output: {tail})" if tail else ""))


def _frame(kind: bytes, payload: bytes = b"") -> bytes:
    return kind + _LEN.pack(len(payload)) + payload


def _write_all(fd: int, data: bytes) -> None:
    """Write ``data`` whole (a pipe takes a large frame in pieces)."""
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def _read_exact(fd: int, n: int) -> bytes:
    """``n`` bytes from ``fd``; EOFError when the pipe ends first."""
    data = os.read(fd, n) if n else b""
    while len(data) < n:
        more = os.read(fd, n - len(data))
        if not more:
            raise EOFError
        data += more
    return data


def _exchange_file() -> int:
    """A file descriptor for the shared memory of a worker: an anonymous Linux ``memfd``,
    elsewhere an unlinked temporary file (both freed when the last process closes them)."""
    if hasattr(os, "memfd_create"):
        return os.memfd_create("metro-cosim-exchange", 0)
    with tempfile.TemporaryFile(prefix="metro_exchange_") as f:
        return os.dup(f.fileno())


class WorkerProcess:
    """One worker process (``python -m orchestrator.master.remote``), its two pipes and its
    shared memory (the instances' step slots, :meth:`slot`).

    ``fmu_log``: the run's :class:`~orchestrator.master.fmu_log.FmuLog` (receives the FMU
    messages the worker forwards);
    ``fmi_call_logger(instance, message)``: receives the FMI call-log lines;
    ``log_path``: file for the worker's stdout and stderr (default: discarded).
    """

    def __init__(self, name: str, fmu_log, *, fmi_call_logger=None, log_path: str | Path | None = None):
        self.name = name
        self.fmu_log = fmu_log
        self.fmi_call_logger = fmi_call_logger
        self.log_path = Path(log_path) if log_path else None
        self.pending = 0            # replies not yet read
        self._died: WorkerDied | None = None
        self._next_iid = 0
        self.md_sent: set[str] = set()
        self._shm_size = 0          # bytes of the shared memory in use (slots)
        self._maps: list[mmap.mmap] = []
        self._slots = 0
        r1, w1 = os.pipe()          # master -> worker
        r2, w2 = os.pipe()          # worker -> master
        shm = _exchange_file()
        env = child_env()
        out = open(self.log_path, "wb") if self.log_path else subprocess.DEVNULL
        try:
            self.proc = subprocess.Popen([sys.executable, "-m", "orchestrator.master.remote",
                                          str(r1), str(w2), str(shm)],
                                         pass_fds=(r1, w2, shm), stdin=subprocess.DEVNULL, stdout=out,
                                         stderr=subprocess.STDOUT, env=env, close_fds=True)
        except BaseException:
            for fd in (w1, r2, shm):
                os.close(fd)
            raise
        finally:
            os.close(r1)            # the worker's ends: only the worker holds them now
            os.close(w2)
            if out is not subprocess.DEVNULL:
                out.close()
        self._tx = Connection(w1, readable=False)     # owners of the pipe ends (close())
        self._rx = Connection(r2, writable=False)
        self._shm = os.fdopen(shm, "r+b", buffering=0)
        self._wfd, self._rfd = w1, r2
        self._finalizer = weakref.finalize(self, reap, self.proc, [self._tx, self._rx, self._shm])

    @property
    def pid(self) -> int:
        return self.proc.pid

    @property
    def alive(self) -> bool:
        return self._died is None and self.proc.poll() is None

    def new_iid(self) -> int:
        self._next_iid += 1
        return self._next_iid

    # -- shared memory ----------------------------------------------------------------------
    def slot(self, n_values: int) -> tuple[int, int, mmap.mmap]:
        """A new step slot of ``n_values`` float64: ``(number, byte offset, mapping)``, the
        mapping covering the whole shared memory as it is now."""
        if self._slots >= _MAX_SLOTS:
            raise RuntimeError(f"{self.name}: more than {_MAX_SLOTS} stepping instances in one worker")
        offset = -(-self._shm_size // _SLOT_ALIGN) * _SLOT_ALIGN
        self._shm_size = offset + 8 * n_values
        os.ftruncate(self._shm.fileno(), self._shm_size)
        mm = mmap.mmap(self._shm.fileno(), self._shm_size)
        self._maps.append(mm)          # the slot's arrays are views of it: kept while we live
        self._slots += 1
        return self._slots - 1, offset, mm

    # -- frames ---------------------------------------------------------------------------
    def died(self) -> WorkerDied:
        """The :class:`WorkerDied` error for this worker (waits for its exit code)."""
        if self._died is None:
            rc = wait_exit(self.proc, 5.0, kill=True)    # pipe gone: the process may hang on
            self._died = WorkerDied(self.name, self.proc.pid, rc, self.log_path)
            self._finalizer()
        return WorkerDied(self.name, self.proc.pid, self._died.returncode, self.log_path)

    def send(self, frame: bytes) -> None:
        """Send one request, a frame or a step byte (after reading any reply still pending)."""
        if self._died is not None:
            raise self.died()
        if self.pending:
            self.drain()
        try:
            _write_all(self._wfd, frame)
        except (OSError, ValueError):
            raise self.died() from None
        self.pending += 1

    def recv(self) -> tuple[bytes, bytes]:
        """The next reply ``(kind, payload)``; forwards log frames on the way."""
        if self._died is not None:
            raise self.died()
        fd = self._rfd
        while True:
            try:
                kind = os.read(fd, 1)
                if kind == _STEPPED:
                    self.pending -= 1
                    return kind, b""
                if not kind:
                    raise EOFError
                msg = _read_exact(fd, _LEN.unpack(_read_exact(fd, 4))[0])
            except (EOFError, OSError, ValueError, struct.error):
                raise self.died() from None
            if kind == _L:
                self.fmu_log.add(*pickle.loads(msg))
                continue
            if kind == _F:
                if self.fmi_call_logger is not None:
                    self.fmi_call_logger(*pickle.loads(msg))
                continue
            if kind == _P:                  # a progress line the FMU wrote (compiling ...)
                sys.stderr.write(msg.decode("utf-8", "replace"))
                sys.stderr.flush()
                continue
            self.pending -= 1
            return kind, msg

    def drain(self, timeout: float | None = None) -> bool:
        """Read and drop the pending replies (of requests whose outcome no longer matters,
        e.g. the other workers' steps after a failure). False on timeout."""
        while self.pending:
            if timeout is not None and self._died is None and not select.select([self._rfd], [], [], timeout)[0]:
                return False
            self.recv()
        return True

    def call(self, op: str, iid: int, *args):
        """One call and its reply: the result, an outputs array, or :class:`RemoteCallError`."""
        self.send(_frame(_C, pickle.dumps((op, iid, args), _PICKLE)))
        return self.reply()

    def reply(self):
        kind, msg = self.recv()
        if kind == _STEPPED:
            return None
        if kind == _O:
            return np.frombuffer(msg, dtype=np.float64)
        if kind == _R:
            return pickle.loads(msg)
        if kind == _E:
            what, status, type_name, text = pickle.loads(msg)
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
                    _write_all(self._wfd, _frame(_C, pickle.dumps(("quit", 0, ()), _PICKLE)))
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
    :class:`~orchestrator.master.instances.LocalInstance`."""

    remote = True

    def __init__(self, worker: WorkerProcess, name: str, md, unzip_dir: str, instance_name: str | None = None):
        from .instances import real_outputs

        self.worker = worker
        self.iid = worker.new_iid()
        self.name = name
        self.instance_name = instance_name or name
        self.md = md
        self.vars = {v.name: v for v in md.modelVariables}
        self.state = "loaded"
        self.out_names = real_outputs(md)
        self.out_index = {n: i for i, n in enumerate(self.out_names)}
        self.n_out = len(self.out_names)
        self.out = np.zeros(self.n_out)
        self.in_names: list[str] = []
        self.inp = np.zeros(0)
        self.n_in = 0
        md_bytes = None
        if unzip_dir not in worker.md_sent:
            md_bytes = pickle.dumps(md, _PICKLE)
        worker.call("new", self.iid, name, self.instance_name, unzip_dir, md_bytes,
                    worker.fmi_call_logger is not None)
        worker.md_sent.add(unzip_dir)

    def _call(self, op: str, *args):
        return self.worker.call(op, self.iid, *args)

    # -- FMI calls (same names and effects as LocalInstance) --------------------------------
    def instantiate_begin(self) -> None:
        """Start fmi2Instantiate (the execution starts all workers' before it waits for
        one: the FMUs' Python loads in parallel); :meth:`instantiate` then waits for it."""
        self.worker.send(_frame(_C, pickle.dumps(("instantiate", self.iid, ()), _PICKLE)))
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

    def output(self, name: str) -> float:
        return float(self.out[self.out_index[name]])

    def serialize_state(self) -> bytes:
        """The FMU's serialized state, taken in the worker (a checkpoint)."""
        return self._call("serialize_state")

    def restore_state(self, data: bytes) -> None:
        """Put a state of :meth:`serialize_state` back, in the worker."""
        self._call("restore_state", bytes(data))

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

    # -- the macro step: one byte each way, the values in shared memory -----------------------
    def bind_output_buffer(self, glob, offset: int) -> None:
        """Make ``out`` a view of ``glob`` (a ctypes double array) at ``offset``."""
        if self.n_out:
            view = np.ctypeslib.as_array(glob)[offset:offset + self.n_out]
            view[:] = self.out
            self.out = view

    def port(self, source: np.ndarray, glob, clock_t, clock_h, *, share: bool = True) -> Port:
        """The instance's step slot in the worker's shared memory (``t``, ``h``, ``n_in``
        inputs, ``n_out`` outputs; ``inp`` becomes its input array). ``push()`` does
        nothing (the inputs are in the slot already), ``step()`` writes ``t`` and ``h``
        and sends the slot's byte, ``pull()`` waits for the reply and copies the outputs
        into ``out``. A failure raises :class:`RemoteCallError` (naming the FMI function)
        or :class:`WorkerDied`."""
        worker, n_in, n_out = self.worker, self.n_in, self.n_out
        number, offset, mm = worker.slot(2 + n_in + n_out)
        view = np.frombuffer(mm, dtype=np.float64, count=2 + n_in + n_out, offset=offset)
        slot_in, slot_out = view[2:2 + n_in], view[2 + n_in:]
        slot_in[:] = self.inp
        self.inp = slot_in
        self._call("port", number, offset, n_in, n_out)
        t_slot = ctypes.c_double.from_buffer(mm, offset)
        h_slot = ctypes.c_double.from_buffer(mm, offset + 8)
        request, out, send, reply = bytes([number]), self.out, worker.send, worker.reply

        def step() -> int:
            t_slot.value = clock_t.value
            h_slot.value = clock_h.value
            send(request)
            return 0

        if n_out:
            def pull() -> int:
                reply()
                out[:] = slot_out
                return 0
        else:
            def pull() -> int:
                reply()
                return 0

        return Port(self, self.inp, np.asarray(source, dtype=np.intp), False, push=_ok, step=step, pull=pull)


def _ok() -> int:
    return 0


# ----------------------------------------------------------------------------------------
# the worker side
def serve(fd_in: int, fd_out: int, fd_shm: int | None = None) -> None:
    """The worker's loop: serve the master's calls until ``quit`` or EOF, free, exit."""
    import faulthandler

    signal.signal(signal.SIGINT, signal.SIG_IGN)     # Ctrl-C is the master's to handle
    faulthandler.enable()                             # a crash dumps the stack into the log

    from fmpy.fmi1 import FMICallException

    from .fmu_log import FmuLog
    from .instances import LocalInstance

    def send(kind: bytes, payload: bytes) -> None:
        _write_all(fd_out, _frame(kind, payload))

    class _ForwardingLog(FmuLog):
        def add(self, name, status, category, text):
            send(_L, pickle.dumps((name, int(status), category, text), _PICKLE))

    fmu_log = _ForwardingLog()

    class _ProgressTee:
        """The worker's stderr (its log file), passing the FMUs' progress lines
        ("metro-cosim: compiling ...") on to the master, which prints them."""

        def __init__(self, stream):
            self._stream = stream

        def write(self, text):
            if text.startswith("metro-cosim: "):
                send(_P, text.encode("utf-8", "replace"))
            return self._stream.write(text)

        def __getattr__(self, name):
            return getattr(self._stream, name)

    sys.stderr = _ProgressTee(sys.stderr)

    def call_logger(instance, message):
        send(_F, pickle.dumps((instance, message), _PICKLE))

    instances: dict[int, LocalInstance] = {}
    mds: dict[str, object] = {}
    slots: list = [None] * _MAX_SLOTS           # (push, step, pull, instance) of a port
    maps: list = []                             # the shared memory mappings (kept)

    def error(inst, what, exc) -> None:
        status = getattr(exc, "status", None)
        if inst is not None and (status if status is not None else 4) >= 4:
            inst.state = "failed"          # fatal: FMI forbids any further call
        send(_E, pickle.dumps((what, status, type(exc).__name__, str(exc)), _PICKLE))

    def bind_port(inst, number, offset, n_in, n_out):
        """The instance's step slot: its fmi2SetReal / fmi2GetReal buffers and fmi2DoStep's
        arguments in the shared memory."""
        size = offset + 8 * (2 + n_in + n_out)
        mm = mmap.mmap(fd_shm, size)
        maps.append(mm)
        glob = (ctypes.c_double * (size // 8)).from_buffer(mm)
        first = offset // 8 + 2
        inputs = np.array(inst.inp)
        inst.bind_output_buffer(glob, first + n_in)
        np.ctypeslib.as_array(glob)[first:first + n_in] = inputs
        port = inst.port(np.arange(first, first + n_in), glob, ctypes.c_double.from_buffer(mm, offset),
                         ctypes.c_double.from_buffer(mm, offset + 8), share=True)
        slots[number] = (port.push, port.step, port.pull, inst)

    read, write = os.read, os.write
    while True:
        try:
            kind = read(fd_in, 1)
            if not kind:
                break
            if kind[0] < _MAX_SLOTS:           # a step: the slot's number
                push, step, pull, inst = slots[kind[0]]
                what = "fmi2SetReal"
                try:
                    st = push()
                    if st <= 1:
                        what = "fmi2DoStep"
                        st = step()
                        if st <= 1:
                            what = "fmi2GetReal"
                            st = pull()
                    if st > 1:
                        raise FMICallException(function=what, status=st)
                except Exception as exc:
                    error(inst, what, exc)
                    continue
                write(fd_out, _STEPPED)
                continue
            msg = _read_exact(fd_in, _LEN.unpack(_read_exact(fd_in, 4))[0])
        except (EOFError, OSError):
            break
        op, iid, args = pickle.loads(msg)
        if op == "quit":
            break
        inst = instances.get(iid)
        try:
            if op == "new":
                comp_name, instance_name, unzip_dir, md_bytes, call_log = args
                if md_bytes is not None:
                    mds[unzip_dir] = pickle.loads(md_bytes)
                instances[iid] = LocalInstance(comp_name, mds[unzip_dir], unzip_dir, fmu_log,
                                               instance_name, call_logger if call_log else None)
                result = None
            elif op == "instantiate":
                result = inst.instantiate(fmu_log.callbacks)
            elif op == "push_inputs":
                if inst.n_in:
                    inst.inp[:] = np.frombuffer(args[0], dtype=np.float64, count=inst.n_in)
                result = inst.push_inputs()
            elif op == "pull_outputs":
                inst.pull_outputs()
                send(_O, inst.out.tobytes())
                continue
            elif op == "port":
                result = bind_port(inst, *args)
            elif op in ("setup_experiment", "set_values", "enter_initialization_mode",
                        "exit_initialization_mode", "prepare_inputs", "do_step", "free",
                        "serialize_state", "restore_state"):
                result = getattr(inst, op)(*args)
            else:
                raise ValueError(f"unknown worker call {op!r}")
        except Exception as exc:
            error(inst, None, exc)
            continue
        send(_R, pickle.dumps(result, _PICKLE))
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
    if len(argv) != 3:
        sys.stderr.write("usage: python -m orchestrator.master.remote FD_IN FD_OUT FD_SHM (started by the master)\n")
        sys.exit(2)
    serve(int(argv[0]), int(argv[1]), int(argv[2]))


if __name__ == "__main__":
    main()
