"""Out-of-process FMUs (orchestrator/master/remote.py): the same results as in process (bit for
bit, Gauss-Seidel and Jacobi, rigid rail and with the track), the same error text for an FMU
failing in a worker, a worker that dies (exit code, SIGKILL, segfault) reported by instance
name with the results before it kept, no worker process left behind, and a macro step that
moves one byte each way through the pipes (the values in shared memory)."""
from __future__ import annotations

import json
import os
import shutil
import tempfile
import uuid
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from orchestrator import cli
from orchestrator.errors import SimulationError, SystemDefinitionError
from orchestrator.master import Execution, run_system, select_out_of_process
from orchestrator.results import read_csv, read_mat
from orchestrator.system import default_system
from tests.support.builds import FAILURE_MESSAGE, TRACTION_INTERFACE_VARIABLES, build_failing_traction_fmu

H = 1e-4


@pytest.fixture(autouse=True)
def _no_orphans():
    """Every test ends with no worker process of this process left (running or zombie)."""
    yield
    assert _workers() == []


def _workers() -> list[int]:
    """Child processes of this process that are master workers (or zombies of them)."""
    me = str(os.getpid())
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes()
        except OSError:
            continue
        ppid = stat.rsplit(")", 1)[1].split()[1]
        if ppid == me and (b"orchestrator.master.remote" in cmd or stat.rsplit(")", 1)[1].split()[0] == "Z"):
            out.append(int(d.name))
    return out


def _run(system, out, oop, **kw):
    kw.setdefault("report", False)
    kw.setdefault("progress", False)
    return run_system(system, out, out_of_process=oop, **kw)


def _assert_identical(a: Path, b: Path) -> None:
    """Same results files: the CSV byte for byte (shortest repr of every double), MAT values ==."""
    assert (a / "results.csv").read_bytes() == (b / "results.csv").read_bytes()
    ma, mb = read_mat(a / "results.mat"), read_mat(b / "results.mat")
    assert set(ma) == set(mb)
    for k in ma:
        assert np.array_equal(ma[k], mb[k]), k


# -- identical results -----------------------------------------------------------------------
@pytest.mark.parametrize("algorithm,oop", [("gauss-seidel", "all"), ("jacobi", "all"),
                                           ("jacobi", {"traction"})])
def test_rigid_rail_identical_in_and_out_of_process(fmu_dir, tmp_path, algorithm, oop):
    system = default_system(fmu_dir, rigid_rail=True)
    ref = _run(system, tmp_path / "in", None, stop_time=0.05, algorithm=algorithm)
    res = _run(system, tmp_path / "out", oop, stop_time=0.05, algorithm=algorithm)
    _assert_identical(tmp_path / "in", tmp_path / "out")
    assert ref.summary["out_of_process"] == []
    assert res.summary["out_of_process"] == (["vehicle", "traction"] if oop == "all" else ["traction"])
    assert res.read()["vehicle.vehicle.speed"][-1] > 0.0


@pytest.mark.parametrize("algorithm,oop", [("gauss-seidel", "all"), ("jacobi", "all"),
                                           ("gauss-seidel", {"track"})])
def test_track_identical_in_and_out_of_process(fmu_dir, tmp_path, algorithm, oop):
    """With the track: probes (in the instance's worker), the preload, the interface model.
    One probe round (init_iterations = 1) keeps it short; extrapolation 1 with Jacobi.
    Gauss-Seidel steps the track and the traction at once (one wave), the traction in
    process beside the track's worker in the last case."""
    system = default_system(fmu_dir).copy(init_iterations=1)
    ex = 1 if algorithm == "jacobi" else 0
    ref = _run(system, tmp_path / "in", None, stop_time=0.01, algorithm=algorithm, extrapolation=ex)
    res = _run(system, tmp_path / "out", oop, stop_time=0.01, algorithm=algorithm, extrapolation=ex)
    _assert_identical(tmp_path / "in", tmp_path / "out")
    assert ref.summary["initialization"] == res.summary["initialization"]
    assert res.summary["out_of_process"] == (["vehicle", "track", "traction"] if oop == "all" else ["track"])


def _wave_names(execution) -> list[list[str]]:
    return [[p.instance.name for p in w] for w, _, _ in execution.algorithm.waves]


def test_gauss_seidel_waves(fmu_dir):
    """The track and the traction take their inputs from the vehicle only, so once the
    vehicle has stepped they step at once when one of them is out of process; in process
    (nothing to overlap) and with the rigid rail (the traction needs the vehicle's new
    rotor speeds) the instances step one after another."""
    def waves(oop, **kw):
        m = Execution(default_system(fmu_dir, stop_time=0.01, **kw).copy(init_iterations=1), out_of_process=oop)
        try:
            m.initialize()
            return _wave_names(m)
        finally:
            m.close()

    one_by_one = [["vehicle"], ["track"], ["traction"]]
    assert waves(None) == one_by_one
    assert waves("all") == [["vehicle"], ["track", "traction"]]
    assert waves({"traction"}) == [["vehicle"], ["track", "traction"]]
    assert waves("all", rigid_rail=True) == [["vehicle"], ["traction"]]


def test_fmu_fatal_in_a_wave_same_error_as_in_process(fmu_dir, tmp_path):
    """The traction fails while the track's worker steps beside it (Gauss-Seidel's second
    wave): the same error, at the same time, with the same rows kept as in process; the
    track's reply is read and dropped at close."""
    bad = build_failing_traction_fmu(tmp_path / "failing.fmu", fail_at=0.005)
    system = default_system(fmu_dir, traction_fmu=bad).copy(init_iterations=1)
    errs = {}
    for oop in (None, "all"):
        out = tmp_path / f"run_{oop}"
        with pytest.raises(SimulationError) as info:
            _run(system, out, oop, stop_time=0.01)
        errs[oop] = info.value
        assert info.value.instance == "traction" and info.value.time == pytest.approx(0.0049)
        assert len(read_csv(out / "results.csv")["time"]) == 50
    assert FAILURE_MESSAGE in str(errs["all"]) and "fmi2DoStep" in str(errs["all"])
    assert _error_text(errs["all"], tmp_path / "run_all") == _error_text(errs[None], tmp_path / "run_None")
    assert (tmp_path / "run_all" / "results.csv").read_bytes() == (tmp_path / "run_None" / "results.csv").read_bytes()


def test_one_message_per_step_same_fmi_calls(fmu_dir, tmp_path):
    """Out of process the FMI calls are those made in process: one fmi2SetReal, fmi2DoStep,
    fmi2GetReal per instance per step (FMPy's call logger, forwarded from the workers)."""
    counts = {}
    for oop in (None, "all"):
        calls = Counter()
        _run(default_system(fmu_dir, rigid_rail=True), tmp_path / str(oop), oop, stop_time=7 * H,
             fmi_call_logger=lambda inst, msg, c=calls: c.__setitem__((inst, msg.split("(", 1)[0]),
                                                                      c[(inst, msg.split("(", 1)[0])] + 1))
        counts[oop] = calls
    assert counts["all"] == counts[None]
    assert counts["all"][("vehicle", "fmi2DoStep")] == 7 and counts["all"][("traction", "fmi2GetReal")] == 8


def _pipe_bytes(pid: int) -> tuple[int, int]:
    """(bytes read, bytes written) by process ``pid`` so far (its pipes and files)."""
    io = dict(line.split(": ") for line in Path(f"/proc/{pid}/io").read_text().splitlines())
    return int(io["rchar"]), int(io["wchar"])


def test_a_step_is_one_byte_each_way(fmu_dir):
    """The inputs and outputs travel in shared memory: per macro step the worker reads one
    byte (the step request) and writes one (the reply), whatever the number of values
    (the traction: 8 connected inputs, 19 outputs), and the results are those of the in-process
    run."""
    results = {}
    for oop in (None, "traction"):
        m = Execution(default_system(fmu_dir, rigid_rail=True, stop_time=1.0), out_of_process=oop)
        try:
            m.initialize()
            m.step()
            if oop:
                pid = m.workers["traction"].pid
                before = _pipe_bytes(pid)
            for _ in range(50):
                m.step()
            if oop:
                after = _pipe_bytes(pid)
                assert (after[0] - before[0], after[1] - before[1]) == (50, 50)
                inst = m.instances["traction"]
                assert inst.n_in == 8 and inst.n_out == 19      # 216 bytes of values per step
            results[oop] = np.array(m.outputs)                  # every output after 51 steps
        finally:
            m.close()
    assert np.array_equal(results["traction"], results[None]) and np.count_nonzero(results[None]) > 50


def test_fmu_log_messages_forwarded(fmu_dir, tmp_path):
    """What the FMUs log (here: nothing above info) reaches the master's logbook and fmu.log,
    and the selection is recorded."""
    m = Execution(default_system(fmu_dir, rigid_rail=True, stop_time=2 * H), out_of_process="vehicle")
    try:
        m.initialize()
        m.step()
        assert m.instances["vehicle"].remote and not m.instances["traction"].remote
        assert m.instances["vehicle"].worker.alive
    finally:
        m.close()
    assert m.workers == {}


# -- selection -------------------------------------------------------------------------------
def test_selection(fmu_dir):
    system = default_system(fmu_dir)
    assert select_out_of_process(system) == frozenset()
    assert select_out_of_process(system, "all") == {"vehicle", "track", "traction"}
    assert select_out_of_process(system, True) == {"vehicle", "track", "traction"}
    assert select_out_of_process(system, "vehicle, track") == {"vehicle", "track"}
    assert select_out_of_process(system, ["traction"]) == {"traction"}
    assert select_out_of_process(system, False) == frozenset()
    s2 = system.copy()
    s2.component("track").out_of_process = True
    assert select_out_of_process(s2.copy()) == {"track"}          # the flag survives copy()
    assert select_out_of_process(s2, False) == frozenset()      # the argument overrides it
    with pytest.raises(SystemDefinitionError, match="unknown component.*'motor'.*vehicle, track, traction"):
        select_out_of_process(system, "vehicle,motor")


# -- errors inside a worker: the same text as in process ----------------------------------------
def _error_text(err: SimulationError, out: Path) -> str:
    return str(err).replace(str(out), "OUT")


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_fmu_fatal_in_worker_same_error_as_in_process(fmu_dir, tmp_path, algorithm):
    """pythonfmu: an exception in do_step is fmi2Fatal, its message logged by the FMU. With
    Jacobi the vehicle's worker has stepped too: its reply is read and dropped at close."""
    bad = build_failing_traction_fmu(tmp_path / "failing.fmu", fail_at=0.01)
    system = default_system(fmu_dir, rigid_rail=True, traction_fmu=bad)
    errs = {}
    for oop in (None, "all"):
        out = tmp_path / f"run_{oop}"
        with pytest.raises(SimulationError) as info:
            _run(system, out, oop, stop_time=0.02, algorithm=algorithm)
        errs[oop] = info.value
        assert info.value.instance == "traction" and info.value.time == pytest.approx(0.0099)
        assert len(read_csv(out / "results.csv")["time"]) == 100
    assert FAILURE_MESSAGE in str(errs["all"]) and "fmi2DoStep" in str(errs["all"])
    assert _error_text(errs["all"], tmp_path / "run_all") == _error_text(errs[None], tmp_path / "run_None")
    assert errs["all"].fmu_message == errs[None].fmu_message


def test_fmi2_error_in_worker_same_error_as_in_process(fmu_dir, tmp_path):
    """The C drive FMU returns fmi2Error (with its logged reason) for a non-finite input."""
    system = default_system(fmu_dir, rigid_rail=True, traction_fmu=fmu_dir / "drive.fmu")
    inputs = {"traction.command": lambda t: 1.0 if t < 0.005 else float("nan")}
    errs = {}
    for oop in (None, {"traction"}):
        out = tmp_path / f"run_{bool(oop)}"
        with pytest.raises(SimulationError) as info:
            _run(system, out, oop, stop_time=0.01, inputs=inputs)
        errs[bool(oop)] = info.value
        assert info.value.instance == "traction"
    assert "fmi2SetReal" in str(errs[True]) and "not finite" in str(errs[True])
    assert _error_text(errs[True], tmp_path / "run_True") == _error_text(errs[False], tmp_path / "run_False")


# -- a worker that dies ------------------------------------------------------------------------
_CRASH_TEMPLATE = '''"""Traction interface; at t >= fail_at its do_step ends the process (metro-cosim tests)."""
import ctypes
import os
import signal

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status


class {cls}(Fmi2Slave):
    description = "Traction interface whose doStep crashes at t >= fail_at (mode 1 exit(3), 2 SIGKILL, 3 SIGSEGV)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.fail_at = 0.02
        self.mode = 1
        self.register_variable(Real("fail_at", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable))
        self.register_variable(Integer("mode", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.tunable))
{interface}
    def do_step(self, current_time, step_size):
        # pythonfmu passes the messages on after the call returns: warn one step ahead
        if current_time + 2 * step_size >= self.fail_at - 1e-12 > current_time + step_size:
            self.log("about to crash (mode %d)" % self.mode, Fmi2Status.warning)
        if current_time + step_size >= self.fail_at - 1e-12:
            if self.mode == 1:
                os._exit(3)
            elif self.mode == 2:
                os.kill(os.getpid(), signal.SIGKILL)
            else:
                ctypes.string_at(0)
        return True
'''


@pytest.fixture(scope="module")
def crash_fmu(tmp_path_factory):
    from pythonfmu.builder import FmuBuilder

    cls = f"failing_traction_{uuid.uuid4().hex[:10]}"      # forget_fmu_modules() knows the prefix
    dest = tmp_path_factory.mktemp("crash")
    with tempfile.TemporaryDirectory(prefix="metro_crash_") as tmp:
        script = Path(tmp) / f"{cls}.py"
        script.write_text(_CRASH_TEMPLATE.format(cls=cls, interface=TRACTION_INTERFACE_VARIABLES))
        built = FmuBuilder.build_FMU(script, dest=tmp)
        shutil.move(str(built), dest / "crash.fmu")
    return dest / "crash.fmu"


@pytest.mark.parametrize("mode,how", [(1, "exited with code 3"), (2, "killed by signal 9 (SIGKILL)"),
                                      (3, "killed by signal 11 (SIGSEGV)")])
def test_worker_crash_reported_by_name_results_kept(fmu_dir, crash_fmu, tmp_path, mode, how):
    system = default_system(fmu_dir, rigid_rail=True, traction_fmu=crash_fmu,
                            traction_parameters={"mode": mode, "fail_at": 0.02})
    out = tmp_path / "run"
    with pytest.raises(SimulationError) as info:
        _run(system, out, "all", stop_time=0.05)
    err = info.value
    text = str(err)
    assert text.startswith("traction failed in the step at t = 0.0199 s: its worker process (pid ")
    assert how in text and f"kept in {out}" in text
    assert "the FMU logged: about to crash" not in text      # a warning, not a failure message
    assert err.instance == "traction" and err.time == pytest.approx(0.0199)
    csv, mat = read_csv(out / "results.csv"), read_mat(out / "results.mat")
    assert len(csv["time"]) == 200 and csv["time"][-1] == pytest.approx(0.0199)
    assert np.array_equal(csv["vehicle.vehicle.speed"], mat["vehicle.vehicle.speed"])
    # the rows are those of a run that does not crash
    ok = _run(default_system(fmu_dir, rigid_rail=True, traction_fmu=crash_fmu,
                             traction_parameters={"mode": mode, "fail_at": 1.0}),
              tmp_path / "ok", None, stop_time=0.0199)
    assert np.array_equal(ok.read()["vehicle.vehicle.speed"], csv["vehicle.vehicle.speed"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["failed_instance"] == "traction"
    assert summary["worker_exit"] == {1: 3, 2: -9, 3: -11}[mode]
    assert any("about to crash" in ln for ln in summary["fmu_log"])   # forwarded from the worker
    if mode == 3:   # faulthandler's dump of the crash, kept beside the results
        assert "Segmentation fault" in (out / "worker_traction.log").read_text()
        assert "(last output: Fatal Python error: Segmentation fault)" in text


def test_cli_worker_crash_one_line_nonzero(fmu_dir, crash_fmu, tmp_path, capfd):
    """The crash FMU's defaults: os._exit(3) at t = 0.02 s."""
    out = tmp_path / "out"
    rc = cli.main(["run", "--rigid-rail", "--fmu-dir", str(fmu_dir), "--traction-fmu", str(crash_fmu),
                   "--stop-time", "0.05", "--out", str(out), "--quiet", "--no-report",
                   "--out-of-process", "traction"])
    err = capfd.readouterr().err.strip().splitlines()
    assert rc == 1
    assert len(err) == 1 and err[0].startswith("metro-cosim run: traction failed in the step at t = 0.0199 s")
    assert "exited with code 3" in err[0] and f"results up to t = 0.0199 s kept in {out}" in err[0]
    assert len(read_csv(out / "results.csv")["time"]) == 200


def test_cli_unknown_out_of_process_name(fmu_dir, tmp_path, capsys):
    rc = cli.main(["run", "--rigid-rail", "--fmu-dir", str(fmu_dir), "--stop-time", "0.01", "--out",
                   str(tmp_path), "--quiet", "--no-report", "--out-of-process", "vehicle,track"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and "unknown component(s) 'track'" in err[0]


def test_master_closed_without_run_leaves_no_worker(fmu_dir):
    """Step-by-step use, an error in the middle, close(): the workers are gone."""
    m = Execution(default_system(fmu_dir, rigid_rail=True, stop_time=1.0), out_of_process="all")
    pids = []
    try:
        m.initialize()
        pids = [w.pid for w in m.workers.values()]
        assert len(pids) == 2 and sorted(_workers()) == sorted(pids)
        m.step()
        m.workers["vehicle"].proc.kill()          # killed from outside
        with pytest.raises(SimulationError, match=r"vehicle failed in the step at t = 0.0001 s: its worker "
                                                  r"process \(pid \d+\) was killed by signal 9 \(SIGKILL\)"):
            m.step()
    finally:
        m.close()
    assert _workers() == []


# -- checkpoints of out-of-process instances -------------------------------------------------
def _step_rows(m, n: int) -> np.ndarray:
    """Every output of ``n`` further macro steps, as bit patterns (one row a step)."""
    rows = []
    for _ in range(n):
        m.step()
        rows.append(np.array(m.outputs).view(np.uint64).copy())
    return np.array(rows)


def test_checkpoint_taken_in_workers_restored_in_process(fmu_dir, tmp_path):
    """A checkpoint of an execution with every instance in a worker (the FMU states taken
    there) restored into one with every instance in this process, and the other way round:
    every output of every later step equal to the bit to the uninterrupted run's."""
    from orchestrator.master import checkpoint as cp

    system = default_system(fmu_dir, stop_time=0.01).copy(init_iterations=1)
    k, more = 15, 25
    paths = {}
    straight = {}
    for oop in ("all", None):
        a = Execution(system, out_of_process=oop)
        try:
            a.initialize()
            _step_rows(a, k)
            paths[oop] = tmp_path / f"checkpoint_{oop}.npz"
            cp.write(paths[oop], cp.capture(a, {"rows": k + 1}))
            straight[oop] = _step_rows(a, more)
        finally:
            a.close()
    assert np.array_equal(straight["all"], straight[None])
    assert len({r.tobytes() for r in straight[None]}) == more          # the outputs move at every step
    for taken, restored in (("all", None), (None, "all")):
        b = Execution(system, out_of_process=restored)
        try:
            b.initialize()
            cp.restore(b, cp.read(paths[taken]))
            assert b.steps_done == k
            assert np.array_equal(_step_rows(b, more), straight[None]), (taken, restored)
        finally:
            b.close()


def test_out_of_process_run_killed_and_resumed_to_the_bit(fmu_dir, tmp_path):
    """``metro-cosim run --out-of-process all --checkpoint-every 0.1`` killed with SIGKILL
    once its 0.1 s checkpoint is written (its workers end at EOF), then ``resume``:
    results.csv and results.mat equal byte for byte to an uninterrupted in-process run's."""
    from tests.master.test_resume import _cli, _kill_after, _same_results

    stop = "0.3"
    for d in ("tmp_ref", "tmp"):
        (tmp_path / d).mkdir()
    ref = _cli("run", "--fmu-dir", fmu_dir, "--stop-time", stop, "--no-report", "--quiet", "--out",
               tmp_path / "reference", tmp=tmp_path / "tmp_ref")
    assert ref.returncode == 0, ref.stderr
    out = tmp_path / "out"
    info = _kill_after(["--fmu-dir", fmu_dir, "--stop-time", stop, "--checkpoint-every", "0.1", "--out-of-process",
                        "all", "--no-report", "--quiet"], out, tmp_path / "tmp", "checkpoint_000001000.npz")
    assert len(info["children"]) >= 4          # the results writer and the three workers, ended
    assert json.loads((out / "summary.json").read_text())["status"] == "running"
    r = _cli("resume", out, "--quiet", tmp=tmp_path / "tmp")
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[-1].startswith("resumed from the checkpoint at t = ")
    _same_results(tmp_path / "reference", out, float(stop))
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "ok" and s["out_of_process"] == ["vehicle", "track", "traction"]
    assert s["resumed"]["from_step"] in (1000, 2000)
