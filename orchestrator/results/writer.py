"""The results writer process: formats and writes the recorder's blocks on another core.

:class:`WriterProcess` is the recorder's side (:class:`~orchestrator.results.ResultRecorder`
with ``background``); :func:`serve` is the writer's, started by :meth:`WriterProcess.start`
as ``python -m orchestrator.results FD_IN FD_OUT FD_SHM NCOLS BLOCK_ROWS SLOTS`` (the two
pipe ends and the shared memory inherited as file descriptors; the repository root first on
``PYTHONPATH``; ``OPENBLAS_NUM_THREADS=1`` unless set; Ctrl-C and SIGTERM ignored: the main
process handles them and closes the files; the writer ends at EOF on its pipe).

Shared memory (a Linux ``memfd``): ``slots`` blocks of ``block_rows`` x ``ncols`` float64
(rows of time [s] then the values), then three int64: the block being filled (its sequence
number, slot, rows so far). Messages (``multiprocessing.connection`` frames, the first byte
the kind): recorder -> writer ``S`` + pickle of the files' state (the recorder made the
files and their headers: paths, sizes, MAT header positions; for a resumed run the rows
already in the files and the time of the last; ``figures``: whether the report draws its
figures, else the statistics keep only summary.json's numbers), ``B`` + ``<qqq>`` (seq,
slot, rows): a full block, ``Q``: close; writer -> recorder ``D`` + ``<qqdqq>`` (seq, rows
on disk, last time [s], CSV size, MAT size [bytes]) per block written and flushed, ``Z``
once the files are closed, ``E`` + text on an error (the writer then exits with code 1);
and, when the columns hold the report's, ``F`` after ``S`` (the report's figure processes
may start; only when figures are drawn) and ``R`` + pickle of the report's statistics over every block
(:mod:`orchestrator.results.statistics`) before ``Z``. Recorder -> writer ``P`` (before ``S``,
sent when :attr:`WriterProcess.figures_wanted` is set true, i.e. while the master
initialises; the recorder's side then starts the figure processes too): the report draws
figures, so the writer imports what the STFT maps need
(:func:`~orchestrator.results.statistics.preload`: ``scipy.signal``, about a second of CPU)
now, not in the first blocks, where the import's thread ran beside the CSV formatting
(whose Arrow kernels release the GIL) and could take the master's core.
On EOF without ``Q`` (the main process died) the writer also writes the rows of the block
being filled, then closes the files. While it has the files open it holds an exclusive
``flock`` on each: ``metro-cosim resume`` waits for it before it cuts them back.
"""
from __future__ import annotations

import fcntl
import mmap
import os
import pickle
import signal
import struct
import subprocess
import sys
import weakref
from multiprocessing.connection import Connection

import numpy as np

from ..processes import child_env, describe_exit, reap, wait_exit
from .csvfile import prepare as prepare_csv, rows_bytes
from .mat import MatResultWriter

#: seconds the writer gets to write what it holds, once its pipes are closed, before it is killed
WRITER_CLOSE_TIMEOUT = 60.0


class WriterFailed(Exception):
    """The writer process ended or reported an error (the message says which).
    ``write_error``: when it could not write a file (a full disk), what it said
    ("cannot write PATH: [Errno 28] No space left on device"), else None."""

    def __init__(self, text: str, write_error: str | None = None):
        super().__init__(text)
        self.write_error = write_error


_B = struct.Struct("<qqq")                 # block: seq, slot, rows
_ACK = struct.Struct("<qqdqq")             # written: seq, rows on disk, last time, csv size, mat size


class WriterProcess:
    """A writer process and its pipes and shared memory, seen from the recorder.

    ``blocks``: the ring, (slots, block_rows, ncols) float64 in shared memory; ``rows``:
    the rows of the block being filled (set at every row: what the writer writes if the
    main process dies). When this object is closed or garbage collected, the pipes are
    closed (the writer writes what it holds and exits) and the writer reaped.
    """

    SLOTS = 4

    def __init__(self, proc, tx, rx, shm_fd, mm, ncols, block_rows, slots):
        self.proc, self._tx, self._rx = proc, tx, rx
        self._shm_fd, self._mm = shm_fd, mm
        self.ncols, self.block_rows, self.slots = ncols, block_rows, slots
        size = slots * block_rows * ncols
        self.blocks = np.frombuffer(mm, dtype="<f8", count=size).reshape((slots, block_rows, ncols))
        self.blocks.fill(0.0)               # the pages faulted in now, not in the first rows
        self._hdr = memoryview(mm)[8 * size:8 * size + 24].cast("q")
        self.rows = self._hdr[2:3]          # rows of the block being filled (set per row)
        self._failed: str | None = None
        self._write_error: str | None = None
        self._closed = False                # the writer said Z (files closed)
        self.statistics = None              # the report's statistics (R), once closed
        self._figures_wanted = None         # not said: True
        self._begun = False
        self._paths = ()
        self._finalizer = weakref.finalize(self, reap, proc, [tx, rx], timeout=WRITER_CLOSE_TIMEOUT)

    @property
    def figures_wanted(self) -> bool:
        """Whether the report draws figures: then the figure processes start when the writer
        sees the report's columns (``F``) and the writer keeps the figures' data (the STFT
        maps, the envelopes); off for runs without figures (``--no-report``, study cases),
        which would only pay for them. True by default. Set true before :meth:`begin`, the
        writer is told at once (``P``: it imports the STFT's modules while the master
        initialises) and the figure processes start at once (at low priority), whatever the
        columns."""
        return self._figures_wanted is not False

    @figures_wanted.setter
    def figures_wanted(self, wanted: bool) -> None:
        wanted = bool(wanted)
        if wanted and self._figures_wanted is not True and not self._begun:
            try:
                self._send(b"P")
            except WriterFailed:           # said again by the next message
                pass
            # the figure processes now too: at SCHED_IDLE they take only what the master and
            # the writer leave of the cores while the master initialises, and have prepared
            # the figures before the last step more often than started at F
            _report_wanted()
        self._figures_wanted = wanted

    @staticmethod
    def available() -> bool:
        return hasattr(os, "memfd_create") and (os.cpu_count() or 1) > 1 and \
            os.environ.get("METRO_COSIM_RECORDER", "").lower() != "inline"

    @classmethod
    def start(cls, ncols: int, block_rows: int = 2000, slots: int | None = None) -> "WriterProcess":
        """Start a writer (returns at once; the process boots meanwhile)."""
        slots = int(slots or cls.SLOTS)
        nbytes = 8 * slots * block_rows * ncols + 24
        fd = os.memfd_create("metro-cosim-results", 0)
        try:
            os.ftruncate(fd, nbytes)
            mm = mmap.mmap(fd, nbytes)
            r1, w1 = os.pipe()
            r2, w2 = os.pipe()
            env = child_env({"OPENBLAS_NUM_THREADS": "1"})
            try:
                proc = subprocess.Popen([sys.executable, "-m", "orchestrator.results", str(r1), str(w2), str(fd),
                                         str(ncols), str(block_rows), str(slots)],
                                        pass_fds=(r1, w2, fd), stdin=subprocess.DEVNULL, env=env, close_fds=True)
            finally:
                os.close(r1)
                os.close(w2)
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)
        return cls(proc, Connection(w1, readable=False), Connection(r2, writable=False), None, mm,
                   ncols, block_rows, slots)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def mark(self, seq: int, slot: int, rows: int) -> None:
        h = self._hdr
        h[2] = rows
        h[1] = slot
        h[0] = seq

    def _dead(self, what: str = "") -> WriterFailed:
        if self._failed is None:
            rc = wait_exit(self.proc, timeout=5.0)
            self._failed = f"the writer process (pid {self.proc.pid}) {describe_exit(rc)}" + (f" {what}" if what else "")
        return WriterFailed(self._failed, self._write_error)

    def _error(self, payload: bytes) -> WriterFailed:
        """The writer's ``E`` report: ``W`` + text for a file it could not write, else text."""
        if payload[:1] == b"W":
            self._write_error = payload[1:].decode("utf-8", "replace")
            self._failed = f"the writer process (pid {self.proc.pid}) failed: {self._write_error}"
        else:
            self._failed = f"the writer process (pid {self.proc.pid}) failed: {payload.decode('utf-8', 'replace')}"
        return WriterFailed(self._failed, self._write_error)

    def _send(self, data: bytes) -> None:
        if self._failed is not None:
            raise WriterFailed(self._failed, self._write_error)
        try:
            self._tx.send_bytes(data)
        except (OSError, EOFError):
            self._check_error()
            raise self._dead() from None

    def _check_error(self) -> None:
        """An error report the writer sent before it ended."""
        try:
            while self._rx.poll():
                msg = self._rx.recv_bytes()
                if msg[:1] == b"E":
                    raise self._error(msg[1:])
        except (OSError, EOFError):
            pass

    def begin(self, state: dict) -> None:
        self._begun = True
        self._paths = tuple(str(p) for p in (state.get("csv"), (state.get("mat") or {}).get("path")) if p)
        # whether the report draws figures: without them the writer keeps no figure data
        self._send(b"S" + pickle.dumps(dict(state, figures=self.figures_wanted), pickle.HIGHEST_PROTOCOL))

    def send_block(self, seq: int, slot: int, rows: int) -> None:
        self._send(b"B" + _B.pack(seq, slot, rows))

    def send_close(self) -> None:
        self._send(b"Q")

    def acks(self, wait: bool):
        """The blocks written since the last call (``wait``: at least one)."""
        out = []
        try:
            while not self._closed and (wait or self._rx.poll()):
                msg = self._rx.recv_bytes()
                kind = msg[:1]
                if kind == b"D":
                    seq, rows, t, cs, ms = _ACK.unpack(msg[1:])
                    out.append((seq, rows, t, (cs, ms)))
                    wait = False
                elif kind == b"Z":
                    self._closed = True
                elif kind == b"F":
                    if self.figures_wanted:
                        _report_wanted()
                elif kind == b"R":
                    self.statistics = pickle.loads(msg[1:])
                elif kind == b"E":
                    raise self._error(msg[1:])
        except (OSError, EOFError):
            raise self._dead() from None
        if wait and not out:
            raise self._dead("before it had written every block")
        return out

    def finish(self) -> None:
        """After ``Q`` and every block acknowledged: wait for ``Z`` and the exit."""
        while not self._closed:
            self.acks(wait=False) if self._rx.poll(0.05) else None
            if not self._closed and self.proc.poll() is not None and not self._rx.poll():
                raise self._dead("before it had closed the files")
        self._finalizer()
        if self.statistics is not None:
            keep_statistics(self._paths, self.statistics)

    def abandon(self) -> None:
        """Stop using this writer (EOF: it writes what it has and exits)."""
        self._finalizer()


def serve(fd_in: int, fd_out: int, fd_shm: int, ncols: int, block_rows: int, slots: int) -> int:
    """The writer process's loop (see the module's description); returns its exit code."""
    rx = Connection(fd_in, writable=False)
    tx = Connection(fd_out, readable=False)
    size = slots * block_rows * ncols
    mm = mmap.mmap(fd_shm, 8 * size + 24)
    blocks = np.frombuffer(mm, dtype="<f8", count=size).reshape((slots, block_rows, ncols))
    hdr = memoryview(mm)[8 * size:8 * size + 24].cast("q")
    prepare_csv()                   # the CSV formatter's imports, while the master initialises
    csv_f = mat = stats = None
    done_seq = -1
    rows_total = 0
    last_t = float("nan")

    def reply(msg: bytes) -> None:
        try:
            tx.send_bytes(msg)
        except OSError:         # the main process is gone: go on writing what it sent
            pass

    def write(block):
        nonlocal rows_total, last_t
        if mat is not None:          # first: on a disk that fills up it keeps what the CSV cannot
            try:
                mat.append_block(block)
                mat.flush()
            except OSError as exc:
                raise _WriteError(mat.path, exc) from None
        if csv_f is not None:
            try:
                csv_f.write(rows_bytes(block))                  # reprs and commas: ASCII
                csv_f.flush()
            except OSError as exc:
                raise _WriteError(csv_f.name, exc) from None
        rows_total += len(block)
        last_t = float(block[-1, 0])

    try:
        while True:
            try:
                msg = rx.recv_bytes()
            except (EOFError, OSError):
                # the main process is gone: the rows of the block it was filling too
                seq, slot, rows = hdr[0], hdr[1], hdr[2]
                if (csv_f or mat) and seq > done_seq and 0 < rows <= block_rows and 0 <= slot < slots:
                    write(blocks[slot][:rows])
                break
            kind = msg[:1]
            if kind == b"B":
                seq, slot, rows = _B.unpack(msg[1:])
                write(blocks[slot][:rows])
                done_seq = seq
                if stats is not None:       # before the reply: then the slot is the recorder's again
                    stats = _feed_statistics(stats, blocks[slot][:rows])
                reply(b"D" + _ACK.pack(seq, rows_total, last_t, csv_f.tell() if csv_f else 0,
                                       mat.size if mat else 0))
            elif kind == b"S":
                state = pickle.loads(msg[1:])
                rows_total = int(state.get("rows", 0))       # > 0: a resumed run's files
                last_t = state.get("last_time")
                last_t = float("nan") if last_t is None else float(last_t)
                if state["csv"] is not None:
                    csv_f = open(state["csv"], "r+b")
                    fcntl.flock(csv_f.fileno(), fcntl.LOCK_EX)    # released at exit: `resume` waits for it
                    csv_f.seek(state["csv_size"])
                if state["mat"] is not None:
                    mat = MatResultWriter.resume(state["mat"], rows_total,
                                                 state.get("last_time", state["mat"]["start_time"]),
                                                 state["mat"]["size"])
                    fcntl.flock(mat._f.fileno(), fcntl.LOCK_EX)
                stats = _start_statistics(state, reply)
            elif kind == b"P":              # figures wanted: their imports now (in a thread)
                _preload_statistics()
            elif kind == b"Q":
                if csv_f is not None:
                    csv_f.close()
                    csv_f = None
                if mat is not None:
                    mat.close()
                    mat = None
                if stats is not None:
                    reply(b"R" + _statistics_result(stats))
                reply(b"Z")
                return 0
    except BaseException as exc:     # disk full, permissions, ...: say so, then end
        text = (b"W" + str(exc).encode("utf-8", "replace") if isinstance(exc, _WriteError)
                else f"{type(exc).__name__}: {exc}".encode("utf-8", "replace"))
        # the files are closed (below) before the reply: the recorder may cut them back at once
        csv_f = _close_quietly(csv_f)
        mat = _close_quietly(mat)
        try:
            tx.send_bytes(b"E" + text)
        except OSError:
            pass
        return 1
    finally:
        _close_quietly(csv_f)
        _close_quietly(mat)
    return 0


# -- the report's statistics (orchestrator.results.statistics) -------------------------------
# They never stop the writing: any failure drops them (the report then reads the files).
#: the thread importing what the STFT maps need (:func:`_preload_statistics`), once started
_PRELOAD = None


def _preload_statistics() -> None:
    global _PRELOAD
    if _PRELOAD is None:
        try:
            from .statistics import preload

            _PRELOAD = preload()          # scipy.signal: the STFT maps only
        except Exception:  # noqa: BLE001
            pass


def _start_statistics(state: dict, reply):
    try:
        from .statistics import for_results_files

        stats = for_results_files(state)
        if stats is not None and stats.figures:
            _preload_statistics()         # started at P already, unless the master never said
            reply(b"F")
        return stats
    except Exception:  # noqa: BLE001
        return None


def _feed_statistics(stats, block):
    try:
        stats.add(block)
        return stats
    except Exception:  # noqa: BLE001
        return None


def _statistics_result(stats) -> bytes:
    try:
        return pickle.dumps(stats.result(bands=False), pickle.HIGHEST_PROTOCOL)   # the master: while it draws
    except Exception:  # noqa: BLE001
        return pickle.dumps(None)


def _report_wanted() -> None:
    """The writer says the columns hold the report's: start its figure processes now, at
    low priority, so they have imported matplotlib when the last row is written."""
    try:
        from ..report_figures import prestart

        prestart()
    except Exception:  # noqa: BLE001 - the figures are then drawn without them
        pass


#: the report's statistics of the last runs' files, by results file path (the report takes them)
_KEPT: dict = {}


def keep_statistics(paths, statistics: dict) -> None:
    for p in paths:
        _KEPT[os.path.realpath(p)] = statistics
    while len(_KEPT) > 8:
        _KEPT.pop(next(iter(_KEPT)))


def take_statistics(path) -> dict | None:
    """The report's statistics the writer process computed over every row of the results
    file ``path`` (and removed from here), or None."""
    key = os.path.realpath(str(path))
    stats = _KEPT.pop(key, None)
    for k in [k for k, v in _KEPT.items() if v is stats]:
        _KEPT.pop(k)
    return stats


class _WriteError(Exception):
    """The writer could not write ``path``: the text names the file and the cause."""

    def __init__(self, path, exc: OSError):
        cause = f"[Errno {exc.errno}] {exc.strerror}" if exc.errno and exc.strerror else str(exc)
        super().__init__(f"cannot write {path}: {cause}")


def _close_quietly(f) -> None:
    """Close a file after a failed write (the data it still buffers may be lost: the
    recorder cuts the file back to its last complete row)."""
    if f is None:
        return None
    try:
        f.close()
    except OSError:
        inner = getattr(f, "_f", None)
        try:
            if inner is not None:
                inner.close()
        except OSError:
            pass
    return None


def main(argv=None) -> None:
    """``python -m orchestrator.results FD_IN FD_OUT FD_SHM NCOLS BLOCK_ROWS SLOTS``."""
    argv = sys.argv[1:] if argv is None else argv
    signal.signal(signal.SIGINT, signal.SIG_IGN)      # the main process handles Ctrl-C and closes
    signal.signal(signal.SIGTERM, signal.SIG_IGN)     # and SIGTERM (sent to the whole process group:
    #                                                   the main process stops and closes; if it dies,
    #                                                   EOF on the pipe ends this writer)
    sys.exit(serve(*map(int, argv[:6])))
