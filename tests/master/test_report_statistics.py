"""The report's statistics computed block by block (the results writer process's) against
the whole-array computation on the same data; the STFT segments against scipy's spectrogram
of the whole signal; the min/max envelope the figures draw; the writer process handing the
statistics over; the figures drawn from the envelope against the figures of every row."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest

from orchestrator.report import report_statistics, summarize, total_wall_time, write_report
from orchestrator.results.statistics import (Envelope, ReportStatistics, Spectrogram, finish_bands, stft_axes,
                                             stft_segment_length)

DT = 1e-4
NAMES = ["vehicle.vehicle.speed", "vehicle.carbody.az", "vehicle.carbody.ax", "vehicle.bogie1.az",
         "vehicle.motor1.az", "vehicle.motor2.az", "vehicle.wheelset1.az", "vehicle.gear1.dte",
         "vehicle.wheel1.contact_force", "traction.tractive_effort", "track.wheel1.rail_z"]


def _signals(n: int, seed: int = 5) -> dict:
    """A car accelerating at 0.9 m/s2 with accelerations at a mesh-like frequency, noise,
    a 70 kN contact force (large mean, small spread: the variance's hard case), a DTE of
    micrometres."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    v = 0.9 * t
    fm = 107 * v / (2 * math.pi * 0.42)
    phase = 2 * math.pi * np.cumsum(fm) * DT
    cols = [v, 0.05 * np.sin(2 * math.pi * 1.3 * t) + 0.01 * rng.standard_normal(n), 0.9 + 0.002 * rng.standard_normal(n),
            0.3 * np.sin(2 * math.pi * 9 * t) + 0.1 * rng.standard_normal(n), 4.0 * np.sin(phase) + rng.standard_normal(n),
            3.0 * np.cos(phase) + rng.standard_normal(n), 20.0 * np.sin(phase + 0.3) + 5 * rng.standard_normal(n),
            1e-5 + 2e-6 * np.sin(phase), 7.0e4 + 1e3 * rng.standard_normal(n), 5e4 - 1e3 * t, -4e-4 + 1e-6 * np.sin(t)]
    data = {"time": t, **dict(zip(NAMES, cols))}
    data["vehicle.gear.gear_teeth"] = np.array(107.0)
    data["vehicle.wheel.radius"] = np.array(0.42)
    return data


def _feed(data: dict, sizes) -> dict:
    names = ["time"] + NAMES
    acc = ReportStatistics(names, {"vehicle.gear.gear_teeth": 107.0, "vehicle.wheel.radius": 0.42})
    block = np.column_stack([data[n] for n in names])
    i = 0
    for k in sizes:
        acc.add(block[i:i + k])
        i += k
    acc.add(block[i:])
    return acc.result()


def _assert_summary_equal(got: dict, want: dict) -> None:
    assert set(got) == set(want)
    assert set(got["signals"]) == set(want["signals"])
    for col, st in want["signals"].items():
        for q, x in st.items():
            y = got["signals"][col][q]
            assert y == x or math.isclose(y, x, rel_tol=1e-12, abs_tol=1e-12 * abs(st["max_abs"])), (col, q, y, x)
    assert got["band_rms"] == want["band_rms"]               # the same float32 arrays, the same FFT
    assert got["band_edges_Hz"] == want["band_edges_Hz"] and got["band_Nyquist_Hz"] == want["band_Nyquist_Hz"]
    for key in ("final_speed_m_s", "final_speed_km_h", "max_speed_m_s", "final_mesh_frequency_Hz",
                "gear_teeth", "wheel_radius_m", "recorded_samples", "time_span_s"):
        assert got[key] == want[key], key
    assert got["distance_m"] == pytest.approx(want["distance_m"], rel=1e-13)


@pytest.mark.parametrize("sizes", [[2000] * 20, [1, 2, 1999, 7, 4096, 13001, 5], []],
                         ids=["writer blocks", "uneven blocks", "one block"])
def test_block_statistics_equal_the_whole_array_statistics(sizes):
    """summary.json's numbers from blocks of rows (as the writer process gets them) are the
    whole-array computation's within float rounding (1e-12 relative; extremes, final values,
    counts and the band RMS exactly): 45 001 rows, 4.5 s at 10 kHz."""
    data = _signals(45001)
    _assert_summary_equal(_feed(data, sizes)["summary"], summarize(data))


def test_stft_by_segments_equals_the_spectrogram_of_the_whole_signal():
    """The STFT computed per run of whole segments as blocks arrive is scipy's spectrogram
    of the whole (mean-removed) signal: the same segments, times and frequencies; the
    magnitudes within 1e-12 of the largest."""
    from scipy.signal import spectrogram

    data = _signals(30001)
    x = np.column_stack([data["vehicle.motor1.az"], data["vehicle.wheelset1.az"]])
    sp = Spectrogram(2)
    for i in range(0, x.shape[0], 2000):
        sp.add(data["time"][i:i + 2000], x[i:i + 2000])
    f, tt, s = sp.result(1.0 / DT, 0.0)
    nper = stft_segment_length(1.0 / DT, x.shape[0])
    assert nper == 1024 and sp.nper == 1024
    for j in range(2):
        fw, tw, sw = spectrogram(x[:, j] - np.mean(x[:, j]), fs=1.0 / DT, nperseg=nper, noverlap=nper * 3 // 4,
                                 scaling="spectrum", mode="magnitude")
        assert s[j].shape == sw.shape
        np.testing.assert_allclose(f, fw, rtol=1e-14)
        np.testing.assert_allclose(tt, tw, rtol=1e-14)
        assert np.max(np.abs(s[j] - sw)) <= 1e-12 * np.max(sw)


def test_short_stft_takes_a_quarter_of_the_samples_per_segment():
    """Below 4 segments' worth of samples the segment is a quarter of the record (as the
    whole-array STFT): 2000 samples, 500 per segment."""
    from scipy.signal import spectrogram

    x = np.sin(2 * math.pi * 700 * np.arange(2000) * DT)[:, None]
    sp = Spectrogram(1)
    sp.add(np.arange(2000) * DT, x)
    f, tt, s = sp.result(1.0 / DT, 0.0)
    _, tw, sw = spectrogram(x[:, 0], fs=1.0 / DT, nperseg=500, noverlap=375, scaling="spectrum", mode="magnitude")
    assert s.shape == (1,) + sw.shape and np.allclose(s[0], sw, rtol=1e-12, atol=1e-15)
    assert np.allclose(tt, tw) and f[np.argmax(s[0][:, 0])] == pytest.approx(700.0, abs=10.0)
    assert stft_axes(1.0 / DT, 500, 3, 0.5)[1].tolist() == pytest.approx([0.525, 0.5375, 0.55])


def test_envelope_keeps_every_bucket_extreme_and_does_not_depend_on_the_blocks():
    """The envelope of 100 001 rows: buckets of 64 rows (1563 buckets, between 1024 and
    2048), each bucket's minimum and maximum at their times, the first and last rows; the
    same points whether the rows come in blocks of 2000, unevenly or at once."""
    rng = np.random.default_rng(1)
    n = 100001
    t = np.arange(n) * DT
    x = np.column_stack([rng.standard_normal(n), np.sin(t * 30)])
    outs = []
    for sizes in ([2000] * 50, [3, 1021, 7, 40000, 9, 50000], []):
        e = Envelope(2, buckets=1024)
        i = 0
        for k in sizes:
            e.add(t[i:i + k], x[i:i + k])
            i += k
        e.add(t[i:], x[i:])
        outs.append(e.lines())
        assert e.size == 64
    for tt, vv in outs[1:]:
        assert np.array_equal(tt, outs[0][0]) and np.array_equal(vv, outs[0][1])
    times, values = outs[0]
    assert times.shape == (2 * math.ceil(n / 64) + 2, 2)
    for j in range(2):
        assert np.all(np.diff(times[:, j]) >= 0)                          # in time order
        assert (times[0, j], values[0, j]) == (t[0], x[0, j]) and (times[-1, j], values[-1, j]) == (t[-1], x[-1, j])
        full = np.pad(x[:, j], (0, 64 * math.ceil(n / 64) - n), mode="edge").reshape(-1, 64)
        pairs = values[1:-1, j].reshape(-1, 2)
        assert np.array_equal(pairs.min(axis=1), full.min(axis=1))
        assert np.array_equal(pairs.max(axis=1), full.max(axis=1))
        # each point is a row of the signal: its value at its time
        idx = np.rint(times[:, j] / DT).astype(int)
        assert np.array_equal(x[idx, j], values[:, j])


def test_band_rms_is_the_periodogram_of_the_whole_signal():
    """The band RMS (scipy.fft, plans cached) equals numpy.fft's periodogram to the bit, for
    a prime length (the 7 s run's 70 001 rows: Bluestein's algorithm) and an even one (its
    Nyquist bin counted once), and the squares add up to the mean square (Parseval)."""
    from orchestrator.results.statistics import band_rms

    rng = np.random.default_rng(4)
    edges = [0.0, 10.0, 100.0, 1000.0, 5000.0]
    for n in (70001, 20000):
        x = (rng.standard_normal(n) + 0.3).astype(np.float32)
        got = band_rms(x, DT, edges)
        spec = np.fft.rfft(x.astype(np.float64))
        power = (spec.real ** 2 + spec.imag ** 2) / (n * n)
        power[1:] *= 2.0
        if n % 2 == 0:
            power[-1] *= 0.5
        f = np.fft.rfftfreq(n, DT)
        for lo, hi in zip(edges[:-1], edges[1:]):
            assert got[f"{lo:g}-{hi:g}"] == math.sqrt(float(np.sum(power[(f >= lo) & (f < hi)])))
        assert got["all"] == math.sqrt(float(np.sum(power)))
        assert math.isclose(got["all"] ** 2, float(np.mean(x.astype(float) ** 2)), rel_tol=1e-9)
        if n % 2:                  # the bands tile 0 .. f_Nyquist (an even count's Nyquist bin is 5 kHz)
            assert math.isclose(sum(v * v for k, v in got.items() if k != "all"), got["all"] ** 2, rel_tol=1e-12)


def test_envelope_of_a_short_run_is_every_row():
    t = np.arange(1500) * DT
    x = np.column_stack([np.cos(t * 100)])
    e = Envelope(1, buckets=1024)
    e.add(t[:700], x[:700])
    e.add(t[700:], x[700:])
    times, values = e.lines()
    assert np.array_equal(times[:, 0], t) and np.array_equal(values[:, 0], x[:, 0])


def test_writer_process_hands_over_the_statistics_of_every_row(tmp_path):
    """A recorder with its writer process: the statistics the writer computed while it
    wrote are those of the results file read back (summary and figure data), and the
    report made from them is the report made from the file."""
    from orchestrator.results import ResultRecorder, WriterProcess
    from orchestrator.results.writer import take_statistics

    if not WriterProcess.available():
        pytest.skip("no writer process on this platform")
    data = _signals(12345)
    rec = ResultRecorder(tmp_path, NAMES, None, 1, csv=True, mat=True,
                         constants={"vehicle.gear.gear_teeth": 107.0, "vehicle.wheel.radius": 0.42},
                         background=True)
    assert rec.background
    rows = np.column_stack([data[n] for n in NAMES])
    for i, t in enumerate(data["time"]):
        rec.record(float(t), rows[i])
    rec.close()
    got = take_statistics(rec.mat_path)
    assert got is not None and got["rows"] == 12345
    assert take_statistics(rec.csv_path) is None                       # taken once, for both files
    want = report_statistics(rec.mat_path)         # read back in blocks of 20 000 rows
    assert "band_rms" not in got["summary"]        # the periodograms are left to the master
    finish_bands(got)
    _assert_summary_equal(got["summary"], want["summary"])
    for col, (tt, vv) in want["lines"].items():
        assert np.array_equal(got["lines"][col][0], tt) and np.array_equal(got["lines"][col][1], vv)
    for col, (f, tt, s) in want["stft"].items():
        assert np.array_equal(got["stft"][col][2], s) and np.array_equal(got["stft"][col][1], tt)
    a = write_report(rec.mat_path, tmp_path / "from_file", {"wall_time_s": 1.0})
    b = write_report(rec.mat_path, tmp_path / "from_writer", {"wall_time_s": 1.0}, statistics=got)
    assert a["figures"] == b["figures"] == [
        "fig05_carbody_az.png", "fig06_bogie_az.png", "fig07_motor_az.png", "fig08_wheelset_az.png", "fig12_dte.png",
        "fig14_contact_force.png", "fig09_stft_motor.png", "fig10_stft_wheelset.png", "fig11_stft_bogie.png",
        "speed.png"]
    assert b["report_timing"]["statistics_during_run"] and set(b["report_timing"]["figure_s"]) == set(b["figures"])


def test_writer_without_figures_keeps_summary_numbers_only(tmp_path):
    """A run without figures (``--no-report``): the writer computes summary.json's numbers
    (the same as with figures, and as the file's) and keeps no envelope, no STFT map, and
    does not say that the figure processes may start."""
    from orchestrator.results import ResultRecorder, WriterProcess
    from orchestrator.results.writer import take_statistics

    if not WriterProcess.available():
        pytest.skip("no writer process on this platform")
    data = _signals(12345)
    writer = WriterProcess.start(1 + len(NAMES), 2000)
    writer.figures_wanted = False
    told = []
    import orchestrator.results.writer as wmod
    old, wmod._report_wanted = wmod._report_wanted, lambda: told.append(1)
    try:
        rec = ResultRecorder(tmp_path, NAMES, None, 1, csv=True, mat=True,
                             constants={"vehicle.gear.gear_teeth": 107.0, "vehicle.wheel.radius": 0.42},
                             background=True, writer=writer)
        rows = np.column_stack([data[n] for n in NAMES])
        for i, t in enumerate(data["time"]):
            rec.record(float(t), rows[i])
        rec.close()
    finally:
        wmod._report_wanted = old
    got = take_statistics(rec.mat_path)
    assert got is not None and got["rows"] == 12345
    assert got["lines"] == {} and got["stft"] == {} and got["mesh_line"] is None and got["fs"] == pytest.approx(1e4)
    assert told == []
    finish_bands(got)
    want = report_statistics(rec.mat_path)
    _assert_summary_equal(got["summary"], want["summary"])
    _assert_summary_equal(report_statistics(rec.mat_path, figures=False)["summary"], want["summary"])
    a = write_report(rec.mat_path, tmp_path / "nofig", {"wall_time_s": 1.0}, figures=False, statistics=got)
    assert a["figures"] == [] and not (tmp_path / "nofig" / "fig05_carbody_az.png").exists()


def test_writer_told_of_figures_imports_the_stft_modules_before_the_files_state():
    """Told that the report draws figures (set while the master initialises, before the
    files' state ``S``), the writer imports ``scipy.signal`` (the STFT maps') at once, not
    in the first blocks; a writer told no figures, booted as long, does not import it."""
    import time

    from orchestrator.results import WriterProcess

    if not WriterProcess.available() or not os.path.exists("/proc/self/maps"):
        pytest.skip("no writer process or no /proc on this platform")

    def loaded(w, what):
        with open(f"/proc/{w.pid}/maps") as f:
            return what in f.read()

    wanted, unwanted = WriterProcess.start(1 + len(NAMES), 2000), WriterProcess.start(1 + len(NAMES), 2000)
    try:
        wanted.figures_wanted = True
        unwanted.figures_wanted = False
        deadline = time.monotonic() + 120.0
        while not (loaded(wanted, "scipy/signal/_sigtools") and loaded(unwanted, "pyarrow")) \
                and time.monotonic() < deadline:
            time.sleep(0.05)
        assert loaded(wanted, "scipy/signal/_sigtools")
        assert loaded(unwanted, "pyarrow") and not loaded(unwanted, "scipy/signal/")
    finally:
        wanted.abandon()
        unwanted.abandon()


def test_a_resumed_files_statistics_are_not_taken_from_the_writer(tmp_path):
    """Files that already hold rows when the writer takes them over (a resumed run): the
    writer's statistics would miss those rows, so it computes none."""
    from orchestrator.results.mat import MatResultWriter
    from orchestrator.results.statistics import for_results_files

    w = MatResultWriter(tmp_path / "r.mat", NAMES)
    fresh = w.state()
    w.append_block(np.zeros((3, 1 + len(NAMES))))
    resumed = w.state()
    w.close()
    assert for_results_files({"csv": None, "csv_size": 0, "mat": resumed}) is None
    assert for_results_files({"csv": None, "csv_size": 0, "mat": fresh}).names == ["time"] + NAMES


def test_figure_from_the_envelope_looks_like_the_figure_of_every_row(tmp_path):
    """The eye cannot tell: a figure of four noisy signals (70 001 rows, the 7 s run's
    count) drawn from the envelope (2190 points a line) differs from the one drawn from
    every row in under 1 % of its pixels by more than a quarter of the colour range (the
    antialiased edges of the dense lines), RMS under 10 of 255; every 32nd row instead
    (about as many points) loses the peaks: RMS over 50, a sixth of the pixels."""
    from matplotlib.testing.compare import calculate_rms
    from PIL import Image

    from orchestrator.report_figures import time_figure

    rng = np.random.default_rng(2)
    n = 70001
    t = np.arange(n) * DT
    x = np.column_stack([k + 0.3 * np.sin(t * 3 * (k + 1)) + 0.1 * rng.standard_normal(n) for k in range(4)])
    e = Envelope(4)
    for i in range(0, n, 2000):
        e.add(t[i:i + 2000], x[i:i + 2000])
    times, values = e.lines()
    assert times.shape[0] < n / 15
    time_figure(tmp_path / "full.png", "t", "m/s$^2$", 1.0, {f"s{k}": (t, x[:, k]) for k in range(4)})
    time_figure(tmp_path / "env.png", "t", "m/s$^2$", 1.0, {f"s{k}": (times[:, k], values[:, k]) for k in range(4)})
    a = np.asarray(Image.open(tmp_path / "full.png").convert("RGB")).astype(float)
    b = np.asarray(Image.open(tmp_path / "env.png").convert("RGB")).astype(float)
    assert a.shape == b.shape == (440, 880, 3)
    assert calculate_rms(a, b) < 10.0 and (np.abs(a - b).max(axis=2) > 64).mean() < 0.01
    time_figure(tmp_path / "sub.png", "t", "m/s$^2$", 1.0, {f"s{k}": (t[::32], x[::32, k]) for k in range(4)})
    c = np.asarray(Image.open(tmp_path / "sub.png").convert("RGB")).astype(float)
    assert calculate_rms(a, c) > 50.0 and (np.abs(a - c).max(axis=2) > 64).mean() > 1 / 6


def test_total_wall_time_of_a_python_call_is_the_run_and_the_report():
    assert total_wall_time({"wall_time_s": 2.5, "wall_time_report_s": 0.25}) == 2.75
    assert total_wall_time({"wall_time_s": 2.5}) == 2.5
    assert total_wall_time({"status": "failed"}) is None


def test_process_age_counts_from_the_interpreter_start():
    import subprocess
    import sys
    import time

    t0 = time.monotonic()
    out = subprocess.run([sys.executable, "-c", "import time; time.sleep(0.4); from orchestrator.report import "
                          "process_age; print(process_age())"], capture_output=True, text=True, check=True,
                         cwd=str(__import__("pathlib").Path(__file__).resolve().parents[2]))
    elapsed = time.monotonic() - t0
    age = float(out.stdout)
    assert 0.4 <= age <= elapsed + 0.02


@pytest.mark.parametrize("report", [False, True])
def test_figure_processes_start_only_when_figures_are_wanted(fmu_dir, tmp_path, report):
    """A run with a report starts the figure processes while it steps (the writer sees the
    report's columns); a run without (``--no-report``, a study's case) starts none."""
    import subprocess
    import sys
    from pathlib import Path

    from orchestrator.results import WriterProcess

    if not WriterProcess.available():
        pytest.skip("no writer process on this platform")
    code = ("import sys; from orchestrator.system import default_system; from orchestrator.master import run_system;"
            "import orchestrator.report_figures as rf;"
            f"r = run_system(default_system(sys.argv[1], rigid_rail=True, stop_time=0.05), sys.argv[2], report={report},"
            " progress=False);"
            "print('servers', rf._servers is not None, 'figures', len(r.summary.get('figures') or []))")
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", code, str(fmu_dir), str(tmp_path / "out")], capture_output=True,
                         text=True, cwd=root, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[:2] == ["servers", str(report)], out.stdout
    assert (int(out.stdout.split()[3]) > 0) == report


def test_a_prepared_figure_draws_the_pixels_of_a_new_one(tmp_path):
    """The figure processes keep each kind of figure prepared (built and drawn with
    stand-in data) and reuse it: a time figure, an STFT map and the speed figure drawn on
    the prepared figure after other data equal, pixel for pixel, those drawn on a figure
    built afresh."""
    from PIL import Image

    import orchestrator.report_figures as rf

    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 7.0, 2190)
    lines = {f"wheel{k}.contact_force": (t, 7e4 + 3e4 * rng.standard_normal(t.size)) for k in range(1, 5)}
    f, tt = np.linspace(0.0, 5000.0, 129), np.linspace(0.05, 6.95, 60)
    jobs = [{"kind": "time", "path": "time.png", "title": "Contact force", "unit": "force [kN]", "scale": 1e-3,
             "lines": lines},
            {"kind": "stft", "path": "stft.png", "title": "Motor 1", "f": f, "tt": tt,
             "s": np.abs(rng.standard_normal((f.size, tt.size))), "fs": 1e4, "t_span": (0.0, 7.0),
             "mesh_line": (t, 40.0 * t)},
            {"kind": "speed", "path": "speed.png", "speed": (t, 0.9 * t), "effort": (t, 1e5 - 1e3 * t)}]

    def pixels(job, folder):
        rf.draw(dict(job, path=tmp_path / folder / job["path"]))
        return np.asarray(Image.open(tmp_path / folder / job["path"]).convert("RGBA"))

    for folder in ("new", "prepared"):
        (tmp_path / folder).mkdir()
    rf._PREPARED.clear()
    new = [pixels(job, "new") for job in jobs]
    rf._PREPARED.clear()
    rf.prepare([rf._key(j["kind"], j) for j in jobs])
    rf.prepare()                                   # the default report's too: other figures in between
    reused = [pixels(job, "prepared") for job in jobs]
    for job, a, b in zip(jobs, new, reused):
        assert a.shape == b.shape and np.array_equal(a, b), job["kind"]
    # and a kind of figure's data do show: other values, other pixels
    other = dict(jobs[0], lines={k: (x, 0.5 * y) for k, (x, y) in lines.items()})
    assert not np.array_equal(pixels(other, "prepared"), new[0])


def test_the_fixed_title_is_where_matplotlib_places_it(tmp_path):
    """The figures' titles sit at the top of the axes (no automatic placement: it is
    measured twice a figure): the same pixels as matplotlib's automatic placement for a
    time figure, an STFT map and the speed figure; a figure whose y axis shows an offset
    text, which a long title must clear, is drawn with the automatic placement (fixed,
    the title would sit lower: other pixels)."""
    from PIL import Image

    import orchestrator.report_figures as rf

    rng = np.random.default_rng(6)
    t = np.linspace(0.0, 7.0, 2190)
    f, tt = np.linspace(0.0, 5000.0, 129), np.linspace(0.05, 6.95, 60)
    offset = {"kind": "time", "path": "offset.png", "title": "A long title " * 9, "unit": "force [kN]",
              "scale": 1e-3, "lines": {"wheel1.contact_force": (t, 7e7 + rng.standard_normal(t.size))}}
    jobs = [{"kind": "time", "path": "time.png", "title": "Contact force", "unit": "force [kN]", "scale": 1e-3,
             "lines": {f"wheel{k}.contact_force": (t, 7e4 + 3e4 * rng.standard_normal(t.size)) for k in (1, 2)}},
            {"kind": "stft", "path": "stft.png", "title": "Motor 1", "f": f, "tt": tt,
             "s": np.abs(rng.standard_normal((f.size, tt.size))), "fs": 1e4, "t_span": (0.0, 7.0),
             "mesh_line": (t, 40.0 * t)},
            {"kind": "speed", "path": "speed.png", "speed": (t, 0.9 * t), "effort": (t, 1e5 - 1e3 * t)}, offset]

    def pixels(path):
        return np.asarray(Image.open(path).convert("RGBA"))

    def args(job):
        return {k: v for k, v in job.items() if k not in ("kind", "path")}

    for job in jobs:
        auto = rf._build(rf._key(job["kind"], job), fixed_title=False)
        auto.fill(**args(job))
        assert rf._save(auto.fig, tmp_path / ("auto_" + job["path"]))
        assert (job is offset) == bool(auto.ax.yaxis.offsetText.get_text()), job["kind"]
        rf.draw(dict(job, path=tmp_path / job["path"]))
        assert np.array_equal(pixels(tmp_path / job["path"]), pixels(tmp_path / ("auto_" + job["path"]))), job["kind"]
    fixed = rf._build(rf._key("time", offset), fixed_title=True)
    fixed.fill(**args(offset))
    assert rf._save(fixed.fig, tmp_path / "fixed_offset.png")
    assert not np.array_equal(pixels(tmp_path / "fixed_offset.png"), pixels(tmp_path / "auto_offset.png"))


def test_both_figure_servers_draw_the_default_report_with_mathtext_labels(tmp_path):
    """The second figure server is forked from the first once it has prepared the figures:
    it must not read glyphs through the fonts it inherited (a shared file offset: FreeType
    then fails with "invalid outline"). The default report's 13 kinds of figure, drawn
    twice by the two servers, all written."""
    import orchestrator.report_figures as rf

    if not hasattr(os, "fork"):
        pytest.skip("no fork")
    rng = np.random.default_rng(4)
    t = np.linspace(0.0, 7.0, 2190)
    f, tt = np.linspace(0.0, 5000.0, 129), np.linspace(0.05, 6.95, 60)
    jobs = []
    for n, key in enumerate(rf.default_keys()):
        job = {"kind": key[0], "path": tmp_path / f"{n}.png"}
        if key[0] == "time":
            job.update(title=key[1], unit=key[2], scale=1.0,
                       lines={v: (t, rng.standard_normal(t.size)) for v in key[3]})
        elif key[0] == "stft":
            job.update(title=key[1], f=f, tt=tt, s=np.abs(rng.standard_normal((f.size, tt.size))), fs=1e4,
                       t_span=(0.0, 7.0), mesh_line=(t, 40.0 * t))
        else:
            job.update(speed=(t, t), effort=(t, 1e5 - t))
        jobs.append(job)
    servers = rf.FigureServers.start()
    try:
        for _ in range(2):
            done, left = servers.run(jobs)
            assert sorted(done) == sorted(f"{n}.png" for n in range(len(jobs))) and not left
    finally:
        servers.close()
    assert all((tmp_path / f"{n}.png").stat().st_size > 10000 for n in range(len(jobs)))
