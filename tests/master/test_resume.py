"""Checkpoint and restart: ``metro-cosim run --checkpoint-every T`` killed with SIGKILL and
continued by ``metro-cosim resume DIR`` gives ``results.csv`` and ``results.mat`` equal byte
for byte to an uninterrupted run's; the killed run's temporary folders are removed by the
next start; what cannot be resumed is refused, naming the file and why, before anything in
the folder is changed."""
from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from orchestrator.cli import main as cli_main
from orchestrator.master import checkpoint as cp
from orchestrator.master.api import checkpoint_steps
from tests.support.processes import children_of

ROOT = Path(__file__).resolve().parents[2]
STOP = "0.4"             # the short run [s]: checkpoints at 0.1, 0.2, 0.3 s
EVERY = "0.10004"        # rounded to 0.1 s (1000 macro steps of 1e-4 s)


def _env(tmp: Path) -> dict:
    e = dict(os.environ, TMPDIR=str(tmp), PYTHONPATH=str(ROOT))
    e.pop("METRO_COSIM_RECORDER", None)        # the writer process, as a user's run has it
    return e


def _cli(*args, tmp: Path, timeout: float = 600.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *map(str, args)], capture_output=True,
                          text=True, env=_env(tmp), timeout=timeout)


def _kill_after(args: list, out: Path, tmp: Path, checkpoint: str, timeout: float = 600.0,
                sig: int = signal.SIGKILL) -> dict:
    """Start ``metro-cosim run ARGS --out OUT``, SIGKILL it as soon as ``checkpoint`` is in
    ``OUT/checkpoints``; wait until its children (the results writer) have ended too.
    Returns its pid, stderr and the children seen."""
    proc = subprocess.Popen([sys.executable, "-m", "orchestrator.cli", "run", *map(str, args), "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(tmp),
                            start_new_session=True)
    children: set[int] = set()
    t0 = time.monotonic()
    while not (out / "checkpoints" / checkpoint).is_file():
        children |= children_of(proc.pid)
        assert proc.poll() is None, f"ended before {checkpoint}: {proc.communicate()}"
        assert time.monotonic() - t0 < timeout, "timed out"
        time.sleep(0.01)
    children |= children_of(proc.pid)
    for name in ("results.csv", "results.mat"):       # the writer process holds them
        with open(out / name, "rb") as f:
            with pytest.raises(BlockingIOError):
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    os.kill(proc.pid, sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == (-signal.SIGKILL if sig == signal.SIGKILL else 128 + sig), err
    t0 = time.monotonic()
    while [p for p in children if Path(f"/proc/{p}").exists()]:      # the writer ends at EOF on its pipe
        assert time.monotonic() - t0 < 60, "a child of the killed run is still running"
        time.sleep(0.05)
    return {"pid": proc.pid, "stderr": err, "children": children}


def _digest(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _checkpoints(out: Path) -> list[str]:
    return sorted(p.name for p in (out / "checkpoints").glob("checkpoint_*.npz"))


def _same_results(a: Path, b: Path, t_stop: float) -> None:
    """results.csv and results.mat of ``a`` and ``b`` equal byte for byte, and the MAT
    file read by scipy with the header saying every row up to ``t_stop``."""
    assert (a / "results.csv").read_bytes() == (b / "results.csv").read_bytes()
    assert (a / "results.mat").read_bytes() == (b / "results.mat").read_bytes()
    ma, mb = scipy.io.loadmat(a / "results.mat"), scipy.io.loadmat(b / "results.mat")
    assert np.array_equal(ma["data_2"], mb["data_2"]) and np.array_equal(ma["data_1"], mb["data_1"])
    assert mb["data_2"][0, -1] == t_stop and mb["data_1"][0, 1] == t_stop


@pytest.fixture(scope="module")
def runs(fmu_dir, tmp_path_factory):
    """The short run uninterrupted and without checkpoints (the reference), and beside it
    the same run with checkpoints, killed with SIGKILL once its 0.2 s checkpoint is written:
    (the reference's folder, (the killed run's folder as the kill left it, its TMPDIR, what
    _kill_after returned))."""
    base = tmp_path_factory.mktemp("resume")
    for d in ("tmp_ref", "tmp"):
        (base / d).mkdir()
    ref = subprocess.Popen([sys.executable, "-m", "orchestrator.cli", "run", "--fmu-dir", str(fmu_dir), "--stop-time",
                            STOP, "--no-report", "--quiet", "--out", str(base / "reference")],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(base / "tmp_ref"))
    try:
        info = _kill_after(["--fmu-dir", fmu_dir, "--stop-time", STOP, "--checkpoint-every", EVERY, "--no-report",
                            "--quiet"], base / "out", base / "tmp", "checkpoint_000002000.npz")
    finally:
        _, err = ref.communicate(timeout=600)
    assert ref.returncode == 0, err
    pristine = base / "pristine"
    shutil.copytree(base / "out", pristine)
    return base / "reference", (pristine, base / "tmp", info)


@pytest.fixture(scope="module")
def reference(runs):
    return runs[0]


@pytest.fixture(scope="module")
def killed(runs):
    return runs[1]


def _copy(killed, tmp_path) -> Path:
    out = tmp_path / "run"
    shutil.copytree(killed[0], out)
    return out


def test_a_killed_run_is_resumed_to_the_bit(killed, reference, tmp_path):
    pristine, tmp, info = killed
    assert info["stderr"].splitlines()[0] == (
        f"metro-cosim: --checkpoint-every {EVERY} s rounded to 0.1 s (a multiple of the macro step 0.0001 s x "
        f"decimation 1: checkpoints fall on recorded rows)")
    assert json.loads((pristine / "summary.json").read_text())["status"] == "running"     # as SIGKILL left it
    names = _checkpoints(pristine)
    assert names in (["checkpoint_000001000.npz", "checkpoint_000002000.npz"],
                     ["checkpoint_000002000.npz", "checkpoint_000003000.npz"])      # the last two kept
    newest = cp.read(pristine / "checkpoints" / names[-1])
    t_resume = float.fromhex(newest["meta"]["time"])
    assert newest["meta"]["recorder"]["rows"] == newest["meta"]["steps_done"] + 1
    assert (pristine / "results.csv").stat().st_size < (reference / "results.csv").stat().st_size
    # the killed run's FMU extraction folders are in its TMPDIR, named for it
    left = sorted(os.listdir(tmp))
    assert left and all(n.startswith(f"metro_fmu_{info['pid']}-") for n in left), left

    out = _copy(killed, tmp_path)
    r = _cli("resume", out, "--quiet", tmp=tmp)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[-1] == (f"resumed from the checkpoint at t = {t_resume:.9g} s "
                                         f"({out / 'checkpoints' / names[-1]})")
    _same_results(reference, out, float(STOP))
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "ok" and s["recorded_rows"] == 4001 and s["macro_steps"] == 4000
    assert s["resumed"] == {"from_time_s": t_resume, "from_step": int(round(t_resume / 1e-4)),
                            "checkpoint": str(out / "checkpoints" / names[-1])}
    # the resumed run's only possible checkpoint is at 0.3 s (none at the stop time): not when
    # it resumed from there (the kill came after it), nor when the writer process had not
    # written its rows by the run's end (a loaded machine: the run does not wait for the writer,
    # orchestrator/master/checkpoint.py); the summary says what is on disk
    assert s["checkpoints"]["every_steps"] == 1000
    record = (s["checkpoints"]["written"], s["checkpoints"]["last_at_s"])
    assert record in ([(1, 0.3), (0, None)] if t_resume == 0.2 else [(0, None)]), record
    assert _checkpoints(out) == (["checkpoint_000002000.npz", "checkpoint_000003000.npz"] if record[0] else names)
    assert sorted(os.listdir(tmp)) == []       # the killed run's folders removed by the next start, its own too


def test_newest_checkpoint_unreadable_resumes_from_the_one_before(killed, tmp_path):
    from orchestrator.resume import prepare_resume

    out = _copy(killed, tmp_path)
    older, newest = [out / "checkpoints" / n for n in _checkpoints(out)]
    data = bytearray(newest.read_bytes())
    data[len(data) // 2] ^= 0xFF                  # one byte of the track's state flipped
    newest.write_bytes(bytes(data))
    args, checkpoint, notes = prepare_resume(out)
    assert len(notes) == 1 and notes[0].startswith(f"skipped: checkpoint {newest}: cannot be read (") and \
        "CRC" in notes[0], notes
    assert checkpoint["path"] == str(older)
    assert checkpoint["meta"]["steps_done"] == int(older.stem.split("_")[1])
    assert (args.out, args.stop_time, args.checkpoint_every, args.no_report) == (out, float(STOP), float(EVERY), True)


def test_run_into_a_killed_runs_folder_starts_afresh(killed, fmu_dir, tmp_path, capsys):
    out = _copy(killed, tmp_path)
    assert cli_main(["run", "--fmu-dir", str(fmu_dir), "--stop-time", "0.01", "--no-report", "--quiet",
                     "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "ok" and s["recorded_rows"] == 101 and "resumed" not in s
    assert not (out / "checkpoints").exists()                 # the killed run's checkpoints are gone
    assert len((out / "results.csv").read_text().splitlines()) == 1 + 101


def test_resume_waits_for_a_writer_still_writing(killed, tmp_path):
    """The killed run's writer may still be writing its last rows: the files are cut only
    once it has let go of them (its lock)."""
    import threading

    from orchestrator.results.recorder import cut_results

    out = _copy(killed, tmp_path)
    position = cp.read(out / "checkpoints" / _checkpoints(out)[-1])["meta"]["recorder"]
    before = (out / "results.mat").read_bytes()
    holder = open(out / "results.mat", "rb")
    fcntl.flock(holder.fileno(), fcntl.LOCK_EX)
    with pytest.raises(ValueError) as err:
        cut_results(out, position, wait=0.2)
    assert str(err.value) == f"{out}/results.mat is still being written by another process (waited 0.2 s)"
    assert (out / "results.mat").read_bytes() == before
    threading.Timer(0.5, holder.close).start()
    t0 = time.monotonic()
    cut_results(out, position, wait=30)
    assert time.monotonic() - t0 >= 0.4
    m = scipy.io.loadmat(out / "results.mat")
    assert m["data_2"].shape[1] == position["rows"] and m["data_1"][0, 1] == float.fromhex(position["last_time"])
    assert (out / "results.csv").stat().st_size == position["csv_size"]


def _refused(out: Path, capsys) -> str:
    before = _digest(out) if out.is_dir() else None
    assert cli_main(["resume", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    if before is not None:
        assert _digest(out) == before, "a refused resume changed the folder"
    return err[0]


def test_resume_refusals(killed, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert _refused(empty, capsys) == (
        f"metro-cosim resume: {empty}/checkpoints/run.json is missing: the run cannot be rebuilt (was it started "
        f"by 'metro-cosim run --checkpoint-every'?)")
    assert _refused(tmp_path / "nowhere", capsys) == (
        f"metro-cosim resume: {tmp_path / 'nowhere'}: not a folder (resume takes a run's output folder)")

    out = _copy(killed, tmp_path)
    names = _checkpoints(out)
    saved = {n: (out / "checkpoints" / n).read_bytes() for n in names}
    for n in names:
        (out / "checkpoints" / n).unlink()
    assert _refused(out, capsys) == (
        f"metro-cosim resume: {out}: no checkpoint to resume from (no checkpoints/checkpoint_*.npz; the run was "
        f"started without --checkpoint-every, or was stopped before its first checkpoint)")

    (out / "checkpoints" / names[0]).write_bytes(b"garbage")
    (out / "checkpoints" / names[1]).write_bytes(saved[names[1]][:100_000])      # cut short
    p0, p1 = (out / "checkpoints" / n for n in names)
    assert _refused(out, capsys) == (
        f"metro-cosim resume: {out}: no checkpoint can be read: checkpoint {p1}: cannot be read (File is not a "
        f"zip file); checkpoint {p0}: cannot be read (not an .npz file: it does not start with a zip header)")

    # another build of an FMU: the checkpoint's GUID is not the FMU's
    for n, data in saved.items():
        (out / "checkpoints" / n).write_bytes(data)
        c = cp.read(out / "checkpoints" / n)
        guid = c["meta"]["guids"]["traction"]
        c["meta"]["guids"]["traction"] = "00000000-0000-0000-0000-000000000000"
        cp.write(out / "checkpoints" / n, c)
    assert _refused(out, capsys) == (
        f"metro-cosim resume: checkpoint: instance 'traction' was of the FMU with GUID "
        f"'00000000-0000-0000-0000-000000000000', this run's is '{guid}' (another build)")
    for n, data in saved.items():
        (out / "checkpoints" / n).write_bytes(data)

    # results.csv shorter than the checkpoint's rows (not the files this run wrote)
    position = cp.read(out / "checkpoints" / names[1])["meta"]["recorder"]
    with open(out / "results.csv", "r+b") as f:
        f.truncate(1000)
    assert _refused(out, capsys) == (
        f"metro-cosim resume: {out}/results.csv: holds 1000 bytes, fewer than {position['csv_size']} (the "
        f"checkpoint's {position['rows']} rows end at byte {position['csv_size']}); the results cannot be continued "
        f"from the checkpoint")
    shutil.copyfile(killed[0] / "results.csv", out / "results.csv")

    # the run still going: its lock on run.json is held
    lock = cp.hold_run_lock(out)
    try:
        assert _refused(out, capsys) == (
            f"metro-cosim resume: {out}: the run there is still going (another process holds the lock on "
            f"{out}/checkpoints/run.json); stop it first")
    finally:
        lock.release()

    # a completed run
    (out / "summary.json").write_text(json.dumps({"status": "ok"}))
    assert _refused(out, capsys) == (
        f"metro-cosim resume: {out}: the run there completed (summary.json status 'ok'); nothing to resume")


@pytest.mark.parametrize("value,extra,message", [
    ("0", [], "--checkpoint-every 0 s: must be > 0 and finite"),
    ("-1", [], "--checkpoint-every -1 s: must be > 0 and finite"),
    ("nan", [], "--checkpoint-every nan s: must be > 0 and finite"),
    ("inf", [], "--checkpoint-every inf s: must be > 0 and finite"),
    ("0.4", [], "--checkpoint-every 0.4 s: the run lasts 0.4 s, so no checkpoint would be taken"),
])
def test_checkpoint_option_refused(fmu_dir, tmp_path, capsys, value, extra, message):
    out = tmp_path / "out"
    code = cli_main(["run", "--fmu-dir", str(fmu_dir), "--stop-time", STOP, "--checkpoint-every", value,
                     "--out", str(out), *extra])
    assert code == 2
    assert capsys.readouterr().err.strip() == f"metro-cosim run: {message}"
    assert not out.exists()                                  # nothing started


def test_checkpoint_interval_is_a_whole_number_of_recorded_rows():
    assert checkpoint_steps(1.0, 1e-4, 1) == (10000, False)
    assert checkpoint_steps(0.3, 1e-4, 1) == (3000, False)            # 2999.9999999999995 steps
    assert checkpoint_steps(0.10004, 1e-4, 1) == (1000, True)
    assert checkpoint_steps(0.0105, 1e-4, 10) == (100, True)          # 10.5 rows of 1 ms: 10 (round half even)
    assert checkpoint_steps(0.0116, 1e-4, 10) == (120, True)
    assert checkpoint_steps(1e-6, 1e-4, 4) == (4, True)                # at least one recorded row


@pytest.mark.slow
def test_the_7_s_run_killed_at_4_s_and_resumed(fmu_dir, default_run_7s, tmp_path):
    """The paper's 7 s run with a checkpoint every second, killed with SIGKILL at 4 s (as
    soon as the 4 s checkpoint is written), resumed: results.csv and results.mat equal byte
    for byte to an uninterrupted run's (the session's 7 s run, tests/conftest.py), the
    report written."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    ref = default_run_7s.out_dir
    assert default_run_7s.summary["status"] == "ok" and default_run_7s.csv_path == ref / "results.csv"
    out = tmp_path / "run"
    info = _kill_after(["--fmu-dir", fmu_dir, "--stop-time", "7", "--checkpoint-every", "1", "--quiet"], out, tmp,
                       "checkpoint_000040000.npz")
    assert json.loads((out / "summary.json").read_text())["status"] == "running"
    assert all(n.startswith(f"metro_fmu_{info['pid']}-") for n in os.listdir(tmp))
    r = _cli("resume", out, "--quiet", tmp=tmp)
    assert r.returncode == 0, r.stderr
    _same_results(ref, out, 7.0)
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "ok" and s["recorded_rows"] == 70001 and s["resumed"]["from_time_s"] in (4.0, 5.0)
    assert (out / "report" / "fig05_carbody_az.png").is_file()
    assert os.listdir(tmp) == []


@pytest.mark.slow
def test_a_run_stopped_by_sigint_is_resumed_to_the_bit(reference, fmu_dir, tmp_path):
    """SIGINT after the 0.2 s checkpoint: the run stops at its next step with the rows up
    to there (past the checkpoint) and ``summary.json`` ``interrupted``; resume cuts the
    files back to the checkpoint and continues: byte-identical results."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    out = tmp_path / "run"
    _kill_after(["--fmu-dir", fmu_dir, "--stop-time", STOP, "--checkpoint-every", "0.1", "--no-report", "--quiet"],
                out, tmp, "checkpoint_000002000.npz", sig=signal.SIGINT)
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["interrupted_at_s"] >= 0.2
    r = _cli("resume", out, "--quiet", tmp=tmp)
    assert r.returncode == 0, r.stderr
    _same_results(reference, out, float(STOP))
    assert json.loads((out / "summary.json").read_text())["resumed"]["from_time_s"] in (0.2, 0.3)
    assert os.listdir(tmp) == []
