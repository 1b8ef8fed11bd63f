"""Parameter studies: the default scenario run once per case, each case in its own process.

    from orchestrator.sweep import run_sweep

    if __name__ == "__main__":
        table = run_sweep({"light": {"vehicle": {"carbody.mass": 30000.0}},
                           "heavy": {"vehicle": {"carbody.mass": 42000.0}}},
                          "out/mass_study", stop_time=2.0)
        print(table["heavy"]["final_speed_km_h"])

A case is a mapping with any of ``vehicle``, ``track``, ``traction`` (parameter values of
that FMU, by name) and ``command`` (traction demand 0..1). Every case runs in a fresh
worker process (``concurrent.futures`` with the ``spawn`` start method: the FMUs share
nothing between cases, and a case that crashes its process is reported, not fatal), its
results in ``OUT/<case>/`` (``results.mat`` by default; ``csv=True`` adds
``results.csv``), the summaries together in ``OUT/sweep.json`` and one row per case in
``OUT/sweep.csv``. A case that fails (a parameter refused, an FMU error, a dead worker)
gets ``status = "failed"`` and its error; the other cases run on.

``workers``: processes at once (default: half the cores, at least 1; each run also
starts a writer process for its results). As with any ``spawn`` pool, a script that calls
:func:`run_sweep` must do so under ``if __name__ == "__main__":`` (the workers import it).
"""
from __future__ import annotations

import csv as _csv
import json
import os
import re
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context
from pathlib import Path
from typing import Mapping

from .errors import SystemDefinitionError

_CASE_KEYS = {"vehicle", "track", "traction", "command"}
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
#: the columns of sweep.csv after ``case`` and ``status``
TABLE_COLUMNS = ("final_speed_km_h", "distance_m", "final_mesh_frequency_Hz", "wall_time_s",
                 "real_time_factor", "error")


def _check_cases(cases: Mapping) -> None:
    if not isinstance(cases, Mapping) or not cases:
        raise SystemDefinitionError(f"sweep: cases must be a non-empty mapping of name -> case, got {cases!r}")
    for name, case in cases.items():
        if not isinstance(name, str) or not _NAME.match(name):
            raise SystemDefinitionError(f"sweep: case name {name!r} is not a plain folder name "
                                        "(letters, digits, '_', '-', '.')")
        if not isinstance(case, Mapping):
            raise SystemDefinitionError(f"sweep: case {name!r} must be a mapping, got {case!r}")
        unknown = set(case) - _CASE_KEYS
        if unknown:
            raise SystemDefinitionError(f"sweep: case {name!r} has unknown keys {sorted(unknown)} "
                                        f"(known: {sorted(_CASE_KEYS)})")


def _run_case(name: str, case: dict, out_dir: str, fmu_dir: str, settings: dict) -> dict:
    """One case, in a worker process: its summary, or the failure."""
    from .errors import CosimError
    from .master import run_system
    from .system import default_system

    try:
        system = default_system(fmu_dir, vehicle_parameters=case.get("vehicle"),
                                track_parameters=case.get("track"),
                                traction_parameters=case.get("traction"),
                                command=float(case.get("command", 1.0)))
        result = run_system(system, Path(out_dir) / name, progress=False, **settings)
        return {"status": "ok", **result.summary}
    except (CosimError, ValueError) as exc:
        return {"status": "failed", "error": str(exc)}


def run_sweep(cases: Mapping[str, Mapping], out_dir: str | Path, *, fmu_dir: str | Path = Path("build") / "fmus",
              workers: int | None = None, stop_time: float | None = None, macro_step: float | None = None,
              algorithm: str | None = None, csv: bool = False, report: bool = False) -> dict[str, dict]:
    """Run every case (see the module docstring); returns {case: summary}, in the cases'
    order, and writes ``sweep.json`` and ``sweep.csv`` into ``out_dir``."""
    _check_cases(cases)
    if workers is None:
        workers = max(1, (os.cpu_count() or 2) // 2)
    if not (isinstance(workers, int) and workers >= 1):
        raise SystemDefinitionError(f"sweep: workers = {workers!r}: must be an integer >= 1")
    fmu_dir = Path(fmu_dir)
    for f in ("vehicle.fmu", "track.fmu", "traction.fmu"):
        if not (fmu_dir / f).is_file():
            raise SystemDefinitionError(f"sweep: {fmu_dir / f} not found (metro-cosim build --out {fmu_dir})")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    settings = {k: v for k, v in dict(stop_time=stop_time, macro_step=macro_step, algorithm=algorithm).items()
                if v is not None}
    settings.update(csv=csv, mat=True, report=report)
    results: dict[str, dict] = {}
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        futures = {name: pool.submit(_run_case, name, dict(case), str(out_dir), str(fmu_dir), settings)
                   for name, case in cases.items()}
        for name, fut in futures.items():
            try:
                results[name] = fut.result()
            except BrokenProcessPool as exc:      # the worker died (a crash inside an FMU)
                results[name] = {"status": "failed", "error": (
                    f"worker process died: {exc} (a crash inside an FMU; or the calling script "
                    "has no `if __name__ == '__main__':` guard, which the spawned workers need)")}
    _write_tables(out_dir, cases, results)
    return results


def _write_tables(out_dir: Path, cases: Mapping, results: dict) -> None:
    (out_dir / "sweep.json").write_text(json.dumps({"cases": {k: dict(v) for k, v in cases.items()},
                                                    "results": results}, indent=1, default=str))
    with open(out_dir / "sweep.csv", "w", newline="") as f:
        w = _csv.writer(f)
        w.writerow(("case", "status") + TABLE_COLUMNS)
        for name, r in results.items():
            w.writerow([name, r.get("status", "")] + [r.get(c, "") for c in TABLE_COLUMNS])
