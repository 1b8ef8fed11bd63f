"""The run report's figures, drawn in parallel by figure processes.

:func:`draw` draws one figure from its data (a *job*: a dict with ``kind`` ``"time"``,
``"stft"`` or ``"speed"`` and what :func:`time_figure`, :func:`stft_figure` or
:func:`speed_figure` take) with matplotlib's object-oriented API and its Agg canvas (no
pyplot, no display). :func:`draw_all` hands a report's jobs, the costliest first, to
:class:`FigureServers`: two processes (``python -m orchestrator.report_figures FD_IN
FD_OUT FD_IN2 FD_OUT2``, one started, the second forked from it once matplotlib is
imported), each taking the next job as soon as it is done with the last.

The servers are started once per process and kept for later reports. :func:`prestart`
starts them while the run goes (:mod:`orchestrator.results.writer`: when the recorder's
writer process is told the report draws figures, while the master initialises, or when
the writer sees the report's columns): at :data:`PRESTART_NICE`
and Linux's SCHED_IDLE policy (below the run's own processes; until the first job) they import matplotlib and prepare the default report's
figures (:func:`prepare`: figures, axes and their ticks, colour bars, titles, labels,
grids, line artists and legends built, the first of each kind drawn to memory with
stand-in data), so that once the last row is written a figure only gets its data, its
layout (``tight_layout`` from a new figure's subplot parameters: the same pixels as a
figure built afresh; titles at the axes' top, where matplotlib's automatic placement puts
them: :func:`_title`) and one rendering. Messages
(``multiprocessing.connection`` frames): master -> server a pickled job, server -> master
``D`` + pickle of (file name, seconds) or ``O`` + pickle of (errno, text, file name) for a
file it could not write, ``E`` + text on another error. A server ends at EOF on its pipe.
"""
from __future__ import annotations

import atexit
import os
import pickle
import subprocess
import sys
import threading
import time
from multiprocessing.connection import Connection

import numpy as np

#: niceness of prestarted figure servers while they import (relative to the run's processes)
PRESTART_NICE = 10
#: figure resolution [dots per inch]
DPI = 110
#: Pillow's PNG options: zlib level 1 with its run-length strategy (the same pixels; measured on
#: the 7 s run's figures: about half the time of level 1's default strategy, 4x faster than
#: level 6, files about as large as level 1's)
PNG_OPTIONS = {"compress_level": 1, "compress_type": 3}      # zlib.Z_RLE


def _figure(size):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path, laid_out=None) -> bool:
    """Lay the figure out, render it once and write the PNG (what ``savefig`` does, but
    ``savefig`` renders a second time); ``laid_out()`` (after the layout) false: neither
    rendered nor written (False returned)."""
    from matplotlib.image import imsave

    fig.tight_layout()
    if laid_out is not None and not laid_out():
        return False
    fig.canvas.draw()
    imsave(path, fig.canvas.buffer_rgba(), format="png", origin="upper", dpi=DPI, pil_kwargs=PNG_OPTIONS)
    return True


def _title(ax, title: str, fixed: bool) -> None:
    """``fixed``: the title at the top of the axes (y = 1), where matplotlib's automatic
    placement puts it unless an axis shows an offset text or labels above the axes (none
    of ours has top labels; :func:`_render` checks the offset texts); the automatic
    placement is measured in the layout and again in the rendering: 7-16 ms a figure."""
    ax.set_title(title, **({"y": 1.0} if fixed else {}))


def _subplotpars(fig) -> dict:
    return {k: getattr(fig.subplotpars, k) for k in ("left", "right", "bottom", "top", "wspace", "hspace")}


# -- prepared figures ----------------------------------------------------------------------
# A figure's static parts (the figure, its axes, colour bar, titles, labels, grid, the line
# artists and their legend) are built once per kind of figure and kept (:func:`_prepared`);
# a figure of that kind then only sets its data artists, lays out and draws. The figure
# servers prepare the default report's figures while the run goes (:func:`prepare`), each
# drawn once to memory so its ticks and the fonts' glyphs exist before the last row.
class _TimeFigure:
    """Signals over time (see :func:`time_figure`)."""

    def __init__(self, title: str, unit: str, labels: tuple, fixed_title: bool = True):
        self.fig = fig = _figure((8, 4))
        self.subplotpars = _subplotpars(fig)
        self.ax = ax = fig.subplots()
        self.lines = [ax.plot([], [], lw=0.6, label=label)[0] for label in labels]
        ax.set_xlabel("time [s]")
        ax.set_ylabel(unit)
        _title(ax, title, fixed_title)
        ax.grid(True, alpha=0.3)
        if len(labels) > 1:
            # a fixed place: loc="best" tests the legend against every point; inside the
            # axes it cannot move tight_layout's margins, so the layout does not measure it
            ax.legend(fontsize=7, ncol=min(4, len(labels)), loc="upper right").set_in_layout(False)

    def fill(self, scale: float, lines: dict, **static) -> None:
        for artist, (x, y) in zip(self.lines, lines.values()):
            artist.set_data(np.asarray(x), np.asarray(y) * scale)
        self.ax.relim()
        self.ax.autoscale_view()


class _StftFigure:
    """A short-time Fourier transform map (see :func:`stft_figure`)."""

    def __init__(self, title: str, with_mesh_line: bool, fixed_title: bool = True):
        from matplotlib.cm import ScalarMappable
        from matplotlib.colors import Normalize

        self.fig = fig = _figure((8, 4.5))
        self.subplotpars = _subplotpars(fig)
        self.ax = ax = fig.subplots()
        self.norm = Normalize(vmin=-60.0, vmax=0.0)
        fig.colorbar(ScalarMappable(self.norm, "viridis"), ax=ax, label="amplitude [dB re 1 m/s$^2$]")
        self.mesh = None
        self.lines = []
        if with_mesh_line:
            for h, style in ((1, "-"), (2, "--"), (3, ":")):
                self.lines += ax.plot([], [], style, color="w", lw=1.0,
                                      label=f"{h} x mesh frequency" if h > 1 else "mesh frequency")
            ax.legend(fontsize=7, loc="upper left").set_in_layout(False)     # inside the axes
        ax.set_xlabel("time [s]")
        ax.set_ylabel("frequency [Hz]")
        _title(ax, title, fixed_title)

    def fill(self, f, tt, s, fs: float, t_span, mesh_line=None, **static) -> None:
        ax = self.ax
        f_top = fs / 2.0
        if mesh_line is not None and mesh_line[1].size and np.max(mesh_line[1]) > 0:
            f_top = min(fs / 2.0, max(200.0, 3.6 * float(np.max(mesh_line[1]))))
        sel = f <= f_top
        mag = 20.0 * np.log10(np.maximum(s[sel], 1e-12))
        vmax = float(np.max(mag)) if mag.size else 0.0
        if self.mesh is not None:
            self.mesh.remove()
        self.norm.vmin, self.norm.vmax = vmax - 60.0, vmax
        self.mesh = ax.pcolormesh(tt, f[sel], mag, shading="auto", cmap="viridis", norm=self.norm)
        if mesh_line is not None:
            x, fm = mesh_line
            for h, artist in zip((1, 2, 3), self.lines):
                artist.set_data(x, h * fm)
        ax.set_ylim(0, f_top)
        ax.set_xlim(t_span[0], t_span[1])


class _SpeedFigure:
    """Speed and tractive effort (see :func:`speed_figure`)."""

    def __init__(self, with_effort: bool, fixed_title: bool = True):
        self.fig = fig = _figure((8, 4))
        self.subplotpars = _subplotpars(fig)
        self.ax = ax = fig.subplots()
        (self.speed,) = ax.plot([], [], color="k", lw=1.2, label="speed")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("speed [km/h]")
        _title(ax, "Speed", fixed_title)
        ax.grid(True, alpha=0.3)
        self.ax2 = self.effort = None
        if with_effort:
            self.ax2 = ax2 = ax.twinx()
            (self.effort,) = ax2.plot([], [], color="tab:red", lw=0.8, label="tractive effort")
            ax2.set_ylabel("tractive effort [kN]", color="tab:red")

    def fill(self, speed, effort=None) -> None:
        self.speed.set_data(np.asarray(speed[0]), np.asarray(speed[1]) * 3.6)
        if self.effort is not None:
            self.effort.set_data(np.asarray(effort[0]), np.asarray(effort[1]) * 1e-3)
        for ax in (self.ax, self.ax2):
            if ax is not None:
                ax.relim()
        for ax in (self.ax, self.ax2):
            if ax is not None:
                ax.autoscale_view()


#: prepared figures by kind (:func:`_key`); at most :data:`PREPARED_KEPT`, the oldest dropped
_PREPARED: dict = {}
PREPARED_KEPT = 32


def _key(kind: str, args: dict) -> tuple:
    if kind == "time":
        return ("time", args["title"], args["unit"], tuple(args["lines"]))
    if kind == "stft":
        return ("stft", args["title"], args.get("mesh_line") is not None)
    return ("speed", args.get("effort") is not None)


def _build(key: tuple, fixed_title: bool = True):
    if key[0] == "time":
        return _TimeFigure(key[1], key[2], key[3], fixed_title)
    if key[0] == "stft":
        return _StftFigure(key[1], key[2], fixed_title)
    return _SpeedFigure(key[1], fixed_title)


def _prepared(key: tuple):
    fig = _PREPARED.pop(key, None)
    if fig is None:
        fig = _build(key)
    _PREPARED[key] = fig                   # the newest last
    while len(_PREPARED) > PREPARED_KEPT:
        _PREPARED.pop(next(iter(_PREPARED)))
    return fig


def _no_offset_text(fig) -> bool:
    """Whether no y axis of ``fig`` shows an offset text (known once laid out)."""
    return not any(ax.yaxis.offsetText.get_text() for ax in fig.axes)


def _render(kind: str, path, args: dict) -> None:
    key = _key(kind, args)
    prepared = _prepared(key)
    prepared.fill(**args)
    # tight_layout from where a new figure starts: the same layout, to the pixel, as a new figure's
    prepared.fig.subplots_adjust(**prepared.subplotpars)
    if not _save(prepared.fig, path, lambda: _no_offset_text(prepared.fig)):
        # an offset text (at the axes' top left) the title may have to clear: placed by matplotlib
        fresh = _build(key, fixed_title=False)
        fresh.fill(**args)
        _save(fresh.fig, path)


def time_figure(path, title: str, unit: str, scale: float, lines: dict) -> None:
    """Signals over time, one line each (``lines``: {label: (times [s], values)}, values
    times ``scale`` in ``unit``); a legend when there are several."""
    _render("time", path, {"title": title, "unit": unit, "scale": scale, "lines": lines})


def stft_figure(path, title: str, f, tt, s, fs: float, t_span, mesh_line=None) -> None:
    """A short-time Fourier transform map: magnitudes ``s`` (frequencies ``f`` [Hz] x
    segment times ``tt`` [s]) in dB re 1 m/s2, the 60 dB below the largest shown, up to
    3.6 times the largest mesh frequency (at least 200 Hz, at most ``fs``/2), with the mesh
    frequency and its 2nd and 3rd harmonics over it (``mesh_line``: (times [s], f_m [Hz]))."""
    _render("stft", path, {"title": title, "f": f, "tt": tt, "s": s, "fs": fs, "t_span": t_span,
                           "mesh_line": mesh_line})


def speed_figure(path, speed, effort=None) -> None:
    """Speed [km/h] over time (``speed``: (times [s], speed [m/s])) and, on a second axis,
    the tractive effort [kN] (``effort``: (times [s], effort [N]))."""
    _render("speed", path, {"speed": speed, "effort": effort})


def draw(job: dict) -> tuple[str, float]:
    """Draw one job's figure; (its file name, seconds taken)."""
    t0 = time.perf_counter()
    args = {k: v for k, v in job.items() if k not in ("kind", "cost", "path")}
    _render(job["kind"], job["path"], args)
    return os.path.basename(str(job["path"])), time.perf_counter() - t0


def cost(job: dict) -> float:
    """A job's estimated drawing time [s of CPU] (what :func:`draw_all` hands out first).
    Fitted to the 7 s run's figures on a prepared figure (CPU at load 2-4): a time figure
    0.075 s, 5 ms a line and 35 ms per 1000 axis heights its lines travel up and down (Agg
    rasterizes every segment's vertical extent: the dense signals' envelopes zigzag over the
    whole axes 3 times a pixel column), an STFT map 0.13 s, the speed figure 0.09 s."""
    if job["kind"] == "stft":
        return 0.13
    if job["kind"] != "time":
        return 0.09
    ys = [np.asarray(y, dtype=float) for _, y in job["lines"].values()]
    ys = [y[np.isfinite(y)] for y in ys]
    ys = [y for y in ys if y.size]
    travel = 0.0
    if ys:
        span = max(float(y.max()) for y in ys) - min(float(y.min()) for y in ys)
        if span > 0:
            travel = sum(float(np.abs(np.diff(y)).sum()) for y in ys) / span
    return 0.075 + 0.005 * len(job["lines"]) + 3.5e-5 * travel


# -- the servers ---------------------------------------------------------------------------
def default_keys() -> list:
    """The kinds of figure (:func:`_key`) of the default report: the time figures with
    every line :mod:`orchestrator.report_columns` gives them, the STFT maps with the mesh
    frequency, speed with the tractive effort."""
    from .report_columns import STFT_FIGURES, TIME_FIGURES, expand

    keys = [("time", title, unit, tuple(v for p in patterns for v in expand(p)))
            for _, title, patterns, unit, _ in TIME_FIGURES]
    keys += [("stft", title, True) for _, title, _ in STFT_FIGURES]
    return keys + [("speed", True)]


#: major ticks made per axis of a prepared figure (the default report's axes show 6-10)
PREPARED_TICKS = 10


def prepare(keys=None, stop=None) -> None:
    """Build the figures of ``keys`` (default: :func:`default_keys`) with their axes' ticks
    made (:data:`PREPARED_TICKS` each) and draw to memory, with stand-in data, the first
    of each kind and unit label (the fonts' glyphs and the labels' mathtext cached), then
    write one PNG to memory (the encoder imported); ``stop()`` true: no more. Measured on
    the 7 s run's 13 figures (CPU, load 2-4): drawing every prepared figure once took about
    1.1 s more to prepare and saved about 0.1 s of the figures' 1.9 s after the run."""
    import io

    from matplotlib.image import imsave

    t = np.linspace(0.0, 1.0, 64)
    fig = None
    drawn = set()
    keys = default_keys() if keys is None else list(keys)
    for key in keys:
        if stop is not None and stop():
            return
        prepared = _prepared(key)
        for ax in prepared.fig.axes:
            ax.xaxis.get_major_ticks(PREPARED_TICKS)
            ax.yaxis.get_major_ticks(PREPARED_TICKS)
        kind = key[:3:2] if key[0] == "time" else key[:1]          # a time figure's unit label
        if kind in drawn:
            continue
        drawn.add(kind)
        fig = prepared
        if key[0] == "time":
            fig.fill(1.0, {label: (t, t * (k + 1)) for k, label in enumerate(key[3])})
        elif key[0] == "stft":
            fig.fill(np.linspace(0, 50, 9), np.linspace(0, 1, 5), np.ones((9, 5)), 100.0, (0.0, 1.0),
                     (t, 10 + t) if key[2] else None)
        else:
            fig.fill((t, t), (t, -t) if key[1] else None)
        fig.fig.tight_layout()
        fig.fig.canvas.draw()
    if fig is not None:
        imsave(io.BytesIO(), fig.fig.canvas.buffer_rgba(), format="png", pil_kwargs=PNG_OPTIONS)


def _warm_up(stop=None) -> None:
    """Import matplotlib and prepare the default report's figures (:func:`prepare`)."""
    prepare(stop=stop)


def _idle(pid: int, idle: bool) -> None:
    """Process ``pid`` (0: this one) to Linux's SCHED_IDLE policy (it runs only on a core
    nothing else wants: a prestarted server prepares its figures without taking the run's
    time, also where the kernel's autogroups make a nice value count only within the
    session) or back to the normal policy, where allowed."""
    try:
        os.sched_setscheduler(pid, os.SCHED_IDLE if idle else os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass


def serve(fd_in: int, fd_out: int) -> int:
    """One server's loop: a job in, its reply out, until EOF."""
    rx = Connection(fd_in, writable=False)
    tx = Connection(fd_out, readable=False)
    while True:
        try:
            msg = rx.recv_bytes()
        except (EOFError, OSError):
            return 0
        try:
            job = pickle.loads(msg)
            reply = b"D" + pickle.dumps(draw(job))
        except OSError as exc:
            reply = b"O" + pickle.dumps((exc.errno, exc.strerror or str(exc), exc.filename))
        except Exception as exc:  # noqa: BLE001 - reported to the master, which raises it
            reply = b"E" + f"{type(exc).__name__}: {exc}".encode("utf-8", "replace")
        try:
            tx.send_bytes(reply)
        except OSError:
            return 0


def _own_fonts() -> None:
    """In a process forked from a figure server: drop the font objects it inherited. A
    FreeType font reads its file as glyphs are needed, and a forked process shares the
    file's offset with its parent: the two processes' reads would interleave (``FT_Load_Glyph
    ... invalid outline``). matplotlib drops its cache of fonts at a fork itself; the parsed
    mathtext labels (``m/s$^2$``) keep theirs, so those are dropped here."""
    from matplotlib import font_manager
    from matplotlib.mathtext import MathTextParser

    font_manager._get_font.cache_clear()
    MathTextParser._parse_cached.cache_clear()


def main(argv=None) -> None:
    """``python -m orchestrator.report_figures NICE FD_IN FD_OUT [FD_IN2 FD_OUT2]``."""
    import select
    import signal

    argv = sys.argv[1:] if argv is None else argv
    signal.signal(signal.SIGINT, signal.SIG_IGN)     # the master handles Ctrl-C; EOF ends this
    nice, fds = int(argv[0]), [int(a) for a in argv[1:]]
    base = os.nice(0)
    if nice > 0:
        os.nice(nice)
        _idle(0, True)
    # prepared until a job comes (the run is over: the rest is drawn afresh)
    _warm_up(stop=lambda: bool(select.select(fds[0::2], [], [], 0)[0]))
    if nice > 0:
        _idle(0, False)
        try:                      # back to the master's niceness to draw (where allowed)
            os.setpriority(os.PRIO_PROCESS, 0, base)
        except OSError:
            pass
    if len(fds) == 4:
        if os.fork() == 0:
            os.close(fds[0])
            os.close(fds[1])
            _own_fonts()
            os._exit(serve(fds[2], fds[3]))
        os.close(fds[2])
        os.close(fds[3])
    sys.exit(serve(fds[0], fds[1]))


class FigureServers:
    """Two figure server processes and their pipes (see the module's description)."""

    def __init__(self, proc, conns):
        self.proc = proc
        self.conns = conns            # [(tx, rx), (tx, rx)]
        self.lock = threading.Lock()

    @classmethod
    def start(cls, nice: int = 0) -> "FigureServers":
        from .processes import child_env

        ends, mine = [], []
        for _ in range(2):
            r1, w1 = os.pipe()
            r2, w2 = os.pipe()
            ends += [r1, w2]
            mine.append((Connection(w1, readable=False), Connection(r2, writable=False)))
        try:
            proc = subprocess.Popen([sys.executable, "-m", "orchestrator.report_figures", str(nice)]
                                    + [str(e) for e in ends], pass_fds=ends, stdin=subprocess.DEVNULL,
                                    env=child_env({"OPENBLAS_NUM_THREADS": "1", "MPLBACKEND": "Agg"}),
                                    close_fds=True)
        finally:
            for e in ends:
                os.close(e)
        return cls(proc, mine)

    def close(self) -> None:
        """Close the pipes and end the servers (they hold no work: every job sent was
        answered; one still importing would only exit once done)."""
        for tx, rx in self.conns:
            for c in (tx, rx):
                try:
                    c.close()
                except OSError:
                    pass
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()

    def hurry(self) -> None:
        """Back to this process's priority, where allowed (servers prestarted at low
        priority that are still importing or preparing when the figures are wanted)."""
        _idle(self.proc.pid, False)
        try:
            os.setpriority(os.PRIO_PROCESS, self.proc.pid, os.getpriority(os.PRIO_PROCESS, 0))
        except OSError:
            pass

    def run(self, jobs: list) -> tuple[dict, list]:
        """Draw ``jobs`` on both servers; ({file name: seconds}, jobs left undrawn because a
        server ended). A file a server could not write raises OSError."""
        queue = sorted(jobs, key=cost, reverse=True)
        done: dict = {}
        failed: list = []
        errors: list = []
        qlock = threading.Lock()

        def worker(tx, rx):
            while True:
                with qlock:
                    if not queue or errors:
                        return
                    job = queue.pop(0)
                try:
                    tx.send_bytes(pickle.dumps(job, pickle.HIGHEST_PROTOCOL))
                    msg = rx.recv_bytes()
                except (OSError, EOFError):
                    with qlock:
                        failed.append(job)
                    return
                kind = msg[:1]
                if kind == b"D":
                    name, secs = pickle.loads(msg[1:])
                    done[name] = secs
                elif kind == b"O":
                    errno, text, filename = pickle.loads(msg[1:])
                    errors.append(OSError(errno, text, filename))
                else:
                    errors.append(RuntimeError(f"figure {os.path.basename(str(job['path']))}: "
                                               + msg[1:].decode("utf-8", "replace")))

        self.hurry()
        with self.lock:
            threads = [threading.Thread(target=worker, args=c, daemon=True) for c in self.conns]
            for th in threads:
                th.start()
            for th in threads:
                th.join()
        if errors:
            raise errors[0]
        return done, failed + queue


_servers: FigureServers | None = None
_servers_lock = threading.Lock()


def available() -> bool:
    """Whether figures are drawn by server processes (two cores or more, and not turned off
    with ``METRO_COSIM_FIGURE_SERVERS=0``)."""
    return (os.cpu_count() or 1) > 1 and os.environ.get("METRO_COSIM_FIGURE_SERVERS", "1") != "0"


def prestart() -> None:
    """Start the figure servers at low priority if they are not running (returns at once)."""
    global _servers
    if not available():
        return
    with _servers_lock:
        if _servers is None or _servers.proc.poll() is not None:
            _servers = FigureServers.start(nice=PRESTART_NICE)


def _take_servers() -> FigureServers | None:
    global _servers
    if not available():
        return None
    with _servers_lock:
        if _servers is None or _servers.proc.poll() is not None:
            _servers = FigureServers.start()
        return _servers


@atexit.register
def _close_servers() -> None:
    global _servers
    if _servers is not None:
        _servers.close()
        _servers = None


def draw_all(jobs: list) -> dict:
    """Draw a report's figures (on the servers where available, what they leave in this
    process); {file name: seconds} in the jobs' order."""
    done: dict = {}
    left = list(jobs)
    servers = _take_servers() if len(jobs) > 1 else None
    if servers is not None:
        got, left = servers.run(jobs)
        done.update(got)
        if left:                       # a server ended: start afresh next time
            _close_servers()
    for job in left:
        name, secs = draw(job)
        done[name] = secs
    order = [os.path.basename(str(j["path"])) for j in jobs]
    return {n: done[n] for n in order if n in done}


if __name__ == "__main__":
    main()
