"""The master's own cost per macro step (issue 6): the generic step path
(``Master.step_begin``/``step_end``, what every run used before) against the specialised
loop, each with the results written in this process (``inline``) and by the writer process
(``background``). Same FMUs, same results (bit-identical: tests/test_recording_speed.py).

    .venv/bin/python benchmarks/master_loop.py [--stop-time 1] [--algorithm gauss-seidel] [--repeat 3]

In this process, interleaved rounds, best of ``--repeat``; wall time of the steps from
``summary.json`` (every output recorded, CSV + MAT).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--stop-time", type=float, default=1.0, help="simulated time [s] (default: %(default)s)")
    ap.add_argument("--algorithm", choices=("gauss-seidel", "jacobi"), default="gauss-seidel")
    ap.add_argument("--repeat", type=int, default=3, help="rounds (default: %(default)s)")
    ap.add_argument("--fmu-dir", type=Path, default=Path("build") / "fmus", help="default: %(default)s")
    a = ap.parse_args(argv)
    if not (a.stop_time > 0) or a.repeat < 1:
        ap.error("--stop-time must be > 0 and --repeat >= 1")
    import os
    import tempfile

    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from orchestrator.commands import ensure_fmus
    from orchestrator.master import Master, default_system

    ensure_fmus(a.fmu_dir)
    cfgs = [(False, False), (False, True), (True, False), (True, True)]
    res = {c: [] for c in cfgs}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(a.repeat):
            for fast, bg in cfgs:
                system = default_system(a.fmu_dir).copy(stop_time=a.stop_time, algorithm=a.algorithm)
                r = Master(system).run(Path(tmp) / "run", progress=False, fast=fast, background=bg)
                res[(fast, bg)].append(r.summary["wall_time_steps_s"] / r.summary["macro_steps"] * 1e6)
    print(f"{a.algorithm}, {a.stop_time:g} s, load average {' / '.join(f'{x:.2f}' for x in os.getloadavg())}\n")
    print("| loop | results written | us per macro step, best | all rounds |")
    print("| --- | --- | --- | --- |")
    for fast, bg in cfgs:
        v = res[(fast, bg)]
        print(f"| {'specialised' if fast else 'generic (step_begin/step_end)'} | {'writer process' if bg else 'in process'} "
              f"| {min(v):.1f} | {', '.join(f'{x:.0f}' for x in v)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
