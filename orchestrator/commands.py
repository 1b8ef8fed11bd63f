"""The master's subcommands of ``metro-cosim``: ``run``, ``resume``, ``reference``, ``ssp``.

Registered by :mod:`orchestrator.cli` (``register(subparsers)``). Errors propagate to
``cli.main``, which prints a one-line reason and exits 1.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

from .studies.cli import register as register_study
from .system import ALGORITHMS, DEFAULT_MACRO_STEP, DEFAULT_STOP_TIME

DEFAULT_FMU_DIR = Path("build") / "fmus"
FMU_NAMES = ("vehicle", "track", "traction")
#: the default of ``run --max-results-gb`` [GB] (orchestrator.master.guards.MAX_RESULTS_BYTES)
MAX_RESULTS_GB = 2.0
#: the reference's exchange step without ``--exchange-step``: the vehicle's solver.step [s]
REFERENCE_STEP = 1e-5


def ensure_fmus(fmu_dir: Path, names=FMU_NAMES) -> None:
    """Build the FMUs into ``fmu_dir`` when one of ``names`` is missing there."""
    missing = [n for n in names if not (fmu_dir / f"{n}.fmu").is_file()]
    if missing:
        from .build import build_all

        print(f"metro-cosim: building FMUs into {fmu_dir} (missing: {', '.join(missing)})", file=sys.stderr)
        build_all(fmu_dir)


class OptionError(ValueError):
    """An option that does not apply to what is run, or a value it cannot take."""


def _refuse_scenario_options(args, what: str) -> None:
    """The built-in scenario's options (``--command``, ``--rigid-rail``, ``--fmu-dir``) do
    not apply to a system read from a file: refuse them, naming them."""
    given = [opt for opt, used in (("--command", args.traction_command is not None),
                                   ("--rigid-rail", bool(args.rigid_rail)),
                                   ("--fmu-dir", args.fmu_dir is not None)) if used]
    if given:
        raise OptionError(f"{', '.join(given)}: {'does' if len(given) == 1 else 'do'} not apply to {what} (they "
                          "set up the built-in scenario; the file defines its own components and values)")


def _system_from_args(args):
    from .system import default_system

    system_path = getattr(args, "system", None)
    if system_path:
        from .ssp import read_ssp

        _refuse_scenario_options(args, f"the system file '{system_path}'")
        system = read_ssp(system_path)
        if args.traction_fmu:
            system.component("traction").source = Path(args.traction_fmu)
        return system
    fmu_dir = Path(args.fmu_dir if args.fmu_dir is not None else DEFAULT_FMU_DIR)
    needed = ["vehicle"] + ([] if args.rigid_rail else ["track"]) + ([] if args.traction_fmu else ["traction"])
    ensure_fmus(fmu_dir, needed)
    return default_system(fmu_dir, traction_fmu=args.traction_fmu, rigid_rail=args.rigid_rail,
                          command=1.0 if args.traction_command is None else args.traction_command)


def _is_ssp(args) -> bool:
    return bool(args.system) and Path(args.system).suffix.lower() == ".ssp"


def _checkpoint_option(args, system, note: bool = True) -> float | None:
    """``--checkpoint-every`` checked against the run's macro step, decimation and length:
    the interval [s] to checkpoint at (rounded to a multiple of macro step x decimation,
    said on stderr when ``note``), or None."""
    every = getattr(args, "checkpoint_every", None)
    if every is None:
        return None
    from .master.api import checkpoint_steps

    h, dec = float(system.macro_step), int(system.decimation)
    try:
        steps, rounded = checkpoint_steps(every, h, dec)
    except ValueError as exc:
        raise OptionError(f"--checkpoint-every {exc}") from None
    span = float(system.stop_time) - float(system.start_time)
    if steps * h >= span * (1 - 1e-12):
        raise OptionError(f"--checkpoint-every {every:g} s: the run lasts {span:g} s, so no checkpoint would be "
                          f"taken")
    if rounded and note:
        print(f"metro-cosim: --checkpoint-every {every:g} s rounded to {steps * h:.9g} s (a multiple of the "
              f"macro step {h:g} s x decimation {dec}: checkpoints fall on recorded rows)", file=sys.stderr)
    return steps * h


def _cmd_run(args, resume: dict | None = None) -> int:
    from .master import run_system
    from .scenarios import DEFAULT_SCENARIO, load_scenario, parse_set, run_scenario

    changes = {"stop_time": args.stop_time, "macro_step": args.macro_step, "algorithm": args.algorithm,
               "extrapolation": args.extrapolation, "decimation": args.decimation}
    limit = args.max_results_gb
    if limit is not None and not (math.isfinite(limit) and limit > 0):
        raise OptionError(f"--max-results-gb {limit:g}: must be > 0")
    options = dict(progress=None if not args.quiet else False, report=not args.no_report,
                   out_of_process=args.out_of_process, csv=not args.no_csv,
                   allow_unstable_step=args.allow_unstable_step,
                   max_results_bytes=(MAX_RESULTS_GB if limit is None else limit) * 1e9)
    checkpointed = getattr(args, "checkpoint_every", None) is not None
    if checkpointed:
        from .resume import run_record

        options.update(run_record=run_record(args), resume=resume)
    sets = parse_set(args.set)
    if _is_ssp(args):
        system = _system_from_args(args)
        _apply_sets_to_system(system, sets)
        if checkpointed:
            options["checkpoint_every"] = _checkpoint_option(args, system.copy(
                **{k: v for k, v in changes.items() if v is not None}), note=resume is None)
        result = run_system(system, args.out, **options, **{k: v for k, v in changes.items() if v is not None})
    else:   # a scenario file, a shipped scenario's name, or the default scenario (the paper's start)
        scenario = load_scenario(args.system or DEFAULT_SCENARIO)
        if args.traction_command is not None:
            sets.append(("traction", "command", args.traction_command))
        if args.rigid_rail:
            scenario = scenario.copy(rigid_rail=True, values={k: v for k, v in scenario.values.items()
                                                              if k != "track"})
        fmu_dir = Path(args.fmu_dir if args.fmu_dir is not None else DEFAULT_FMU_DIR)
        needed = ["vehicle"] + ([] if scenario.rigid_rail else ["track"]) + ([] if args.traction_fmu else ["traction"])
        if checkpointed:
            from types import SimpleNamespace

            eff = {k: getattr(scenario, k) if v is None else v for k, v in changes.items()
                   if k in ("stop_time", "macro_step", "decimation")}
            options["checkpoint_every"] = _checkpoint_option(args, SimpleNamespace(
                start_time=float(getattr(scenario, "start_time", 0.0)), **eff), note=resume is None)
        ensure_fmus(fmu_dir, needed)
        result = run_scenario(scenario, fmu_dir, args.out, traction_fmu=args.traction_fmu, sets=sets, **changes,
                              **options)
    s = result.summary
    if result.csv_path:
        print(f"results: {result.csv_path}")
    if result.mat_path:
        print(f"results (MAT, Dymola format): {result.mat_path}")
    if result.report_dir:
        print(f"report: {result.report_dir}")
    _print_summary(s)
    return 0


def _cmd_resume(args) -> int:
    from .resume import prepare_resume

    run_args, checkpoint, notes = prepare_resume(args.dir)
    for note in notes:
        print(f"metro-cosim resume: {note}", file=sys.stderr)
    if args.quiet:
        run_args.quiet = True
    code = _cmd_run(run_args, resume=checkpoint)
    t = float.fromhex(checkpoint["meta"]["time"])
    print(f"resumed from the checkpoint at t = {t:.9g} s ({checkpoint['path']})")
    return code


def _print_summary(s: dict) -> None:
    parts = []
    if "final_speed_km_h" in s:
        parts.append(f"final speed {s['final_speed_km_h']:.3f} km/h")
    if s.get("wall_time_s") is not None:
        parts.append(f"wall time {s.get('wall_time_total_s') or s['wall_time_s']:.1f} s")
    if s.get("real_time_factor"):
        parts.append(f"real-time factor {s['real_time_factor']:.3g}")
    if parts:
        print(", ".join(parts))


def _cmd_reference(args) -> int:
    from .master.api import prepare_output_folder
    from .reference import run_reference

    h = args.exchange_step
    if h is not None and not (math.isfinite(h) and h > 0):
        raise OptionError(f"--exchange-step {h:g} s: must be > 0 (default: the vehicle's solver.step, "
                          f"{REFERENCE_STEP:g} s)")
    dt = args.record_interval
    if not (math.isfinite(dt) and dt > 0):
        raise OptionError(f"--record-interval {dt:g} s: must be > 0")
    h_eff = REFERENCE_STEP if h is None else h
    n = dt / h_eff
    if n < 1 - 1e-9 or abs(n - round(n)) > 1e-6 * max(1.0, n):
        raise OptionError(f"--record-interval {dt:g} s: must be a whole multiple of the exchange step {h_eff:g} s "
                          f"(e.g. {max(1, round(n)) * h_eff:g} s)")
    from .scenarios import parse_set, reference_arguments

    given = reference_arguments(parse_set(args.set))
    command = given.pop("command", args.traction_command)
    prepare_output_folder(args.out)
    result = run_reference(args.out, stop_time=args.stop_time, exchange_step=args.exchange_step,
                           record_interval=args.record_interval, rigid_rail=args.rigid_rail,
                           command=command, progress=None if not args.quiet else False,
                           report=not args.no_report, **given)
    print(f"results: {result.csv_path}")
    if result.report_dir:
        print(f"report: {result.report_dir}")
    _print_summary(result.summary)
    return 0


def apply_consistent_start_values(system, rounds: int = 2) -> None:
    """Write into ``system``'s components the values our initialization sets and what
    every other connected input receives at the first exchange
    (:func:`orchestrator.master.consistent_start_values`): a third-party master that reads
    only start values then begins from the state ours begins from."""
    from .master import consistent_start_values

    for comp, values in consistent_start_values(system, rounds).items():
        c = system.component(comp)
        c.parameters.update(values["parameters"])
        c.start_values.update(values["start_values"])


def _apply_sets_to_system(system, sets) -> None:
    """``--set`` values on a system's components, each name and value checked against the
    FMUs' model descriptions (orchestrator.scenarios.set_values)."""
    if not sets:
        return
    from .master.instances import load_model_descriptions
    from .scenarios import set_values

    values: dict = {}
    for comp, name, value in sets:
        values.setdefault(comp, {})[name] = value
    set_values(system, load_model_descriptions(system), values, "--set")


def _cmd_ssp(args) -> int:
    from .ssp import write_ssp

    from .scenarios import parse_set

    system = _system_from_args(args)
    _apply_sets_to_system(system, parse_set(args.set))
    if not args.no_preload:
        apply_consistent_start_values(system)
    path = write_ssp(system, args.out)
    print(path)
    return 0


def _set_option(p) -> None:
    p.add_argument("--set", action="append", default=[], metavar="COMPONENT.NAME=VALUE",
                   help="set a parameter or input start value (repeatable), e.g. vehicle.carbody.mass=37000, "
                        "traction.command=0, vehicle.initial_speed=16.7; checked against the FMUs")


def register(subparsers) -> None:
    """Add ``run``, ``resume``, ``reference`` and ``ssp`` to the ``metro-cosim`` parser."""
    def common(p, run_like=True):
        # None defaults: an option given with a system file is refused (it would be ignored)
        p.add_argument("--fmu-dir", type=Path, default=None,
                       help=f"folder of vehicle.fmu, track.fmu, traction.fmu (built there when missing; "
                            f"default: {DEFAULT_FMU_DIR}; built-in scenario only)")
        p.add_argument("--traction-fmu", type=Path, default=None,
                       help="an FMU with the traction interface in place of traction.fmu")
        p.add_argument("--rigid-rail", action="store_true",
                       help="leave the track out: the car runs on a rigid, smooth rail (built-in scenario only)")
        p.add_argument("--command", dest="traction_command", type=float, default=None,
                       help="traction/brake command -1..1 (default: the scenario's, 1 for the paper's start; "
                            "not with an SSP file)")
        _set_option(p)

    p = subparsers.add_parser("run", help="run a scenario or a system (default: the paper's traction start)")
    p.add_argument("system", nargs="?", default=None,
                   help="scenario file (.toml, docs/scenarios.md), a shipped scenario's name (traction_start, "
                        "cruising_60, braking_60, ...) or an SSP 1.0 file (default: traction_start)")
    p.add_argument("--stop-time", type=float, default=None, help=f"stop time [s] (default: the system's, "
                   f"{DEFAULT_STOP_TIME:g} s for the built-in scenario)")
    p.add_argument("--macro-step", type=float, default=None,
                   help=f"communication step [s] (default: the system's, {DEFAULT_MACRO_STEP:g} s)")
    p.add_argument("--algorithm", choices=ALGORITHMS, default=None, help="master algorithm")
    p.add_argument("--extrapolation", type=int, choices=(0, 1), default=None, help="input extrapolation order")
    p.add_argument("--decimation", type=int, default=None, help="record every N-th macro step (default: 1)")
    p.add_argument("--out", type=Path, default=Path("out") / "run", help="output folder (default: %(default)s)")
    p.add_argument("--no-report", action="store_true", help="skip the figures (summary.json is written)")
    p.add_argument("--no-csv", action="store_true",
                   help="write results.mat only (formatting results.csv costs ~40 us a row; the MAT file "
                        "holds the same values, exactly)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--out-of-process", metavar="NAME[,NAME...]|all", default=None,
                   help="run these instances (or all) each in its own worker process; with "
                        "--algorithm jacobi they step in parallel (default: all in this process)")
    p.add_argument("--allow-unstable-step", action="store_true",
                   help="run a macro step above the wheel-rail coupling's measured stable range (for studies "
                        "of the instability; docs/reliability.md)")
    p.add_argument("--max-results-gb", type=float, default=None,
                   help=f"refuse a run whose results would take more than this [GB] (default: {MAX_RESULTS_GB:g})")
    p.add_argument("--checkpoint-every", type=float, default=None, metavar="T",
                   help="checkpoint the run every T seconds of simulated time into OUT/checkpoints (rounded to a "
                        "multiple of macro step x decimation; the last two kept), so that 'metro-cosim resume OUT' "
                        "can continue it after a kill (docs/reliability.md)")
    common(p)
    p.set_defaults(func=_cmd_run)

    p = subparsers.add_parser("resume", help="continue a run killed or stopped after a checkpoint "
                                             "(run --checkpoint-every), in its folder")
    p.add_argument("dir", type=Path, help="the run's output folder (its --out)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_resume)

    p = subparsers.add_parser("reference", help="the same scenario integrated as one system, without FMI")
    p.add_argument("--stop-time", type=float, default=DEFAULT_STOP_TIME, help="stop time [s] (default: %(default)s)")
    p.add_argument("--exchange-step", type=float, default=None,
                   help="exchange step [s] (default: the vehicle's solver.step, 1e-5 s)")
    p.add_argument("--record-interval", type=float, default=DEFAULT_MACRO_STEP,
                   help="interval of the recorded samples [s] (default: %(default)s)")
    p.add_argument("--out", type=Path, default=Path("out") / "reference", help="output folder (default: %(default)s)")
    p.add_argument("--rigid-rail", action="store_true", help="leave the track out (rigid, smooth rail)")
    p.add_argument("--command", dest="traction_command", type=float, default=1.0,
                   help="traction/brake command -1..1 (default: 1)")
    _set_option(p)
    p.add_argument("--no-report", action="store_true", help="skip the figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_reference)

    p = subparsers.add_parser("ssp", help="write the default system as an SSP 1.0 file (FMUs inside)")
    p.add_argument("--out", type=Path, default=Path("build") / "metro_traction.ssp",
                   help="SSP file to write (default: %(default)s)")
    p.add_argument("--no-preload", action="store_true",
                   help="do not compute the consistent initial values (track preload, rail inputs) "
                        "into the .ssv files")
    common(p)
    p.set_defaults(func=_cmd_ssp)

    register_study(subparsers)       # study (orchestrator/studies/cli.py)
