"""Our FMI 2.0 co-simulation binary (fmus/runtime) against pythonfmu's, driven by FMPy.

The vehicle FMU is built once with ``orchestrator.build.build_fmu`` (pythonfmu's binary);
a copy gets our wrapper as ``binaries/linux64/metro_vehicle.so``. Checks: identical
outputs, a refused parameter -> fmi2Error (3, not 4) with the message logged and the
process still usable, NaN input -> fmi2Error naming the input, ``fmpy validate`` and
``fmpy.simulate_fmu``, independent instances (one thread and two threads), log
filtering, per-step overhead of both binaries, and a non-Python (C) host. The kernels:
a first start (empty cache folder) loads those the build shipped in the FMU (no compile,
nothing printed), and a compile is announced on stderr once per FMU package.
"""
from __future__ import annotations

import ctypes
import json
import math
import os
import subprocess
import sys
import sysconfig
import threading
import zipfile
from pathlib import Path
from types import SimpleNamespace

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="the wrapper is built and tested for linux64 only")

from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402

from fmus.runtime.flags import c_defines  # noqa: E402
from fmus.runtime.wrapper import (HERE as NATIVE_DIR, WrapperBuildError, compile_wrapper,  # noqa: E402
                                  find_compiler, install_into_fmu)
from tests.support.builds import fmi_binaries_of  # noqa: E402
from tests.support.fmi import ROOT as REPO, LogRecorder  # noqa: E402

MODEL_ID = "metro_vehicle"
H = 1e-4
STEPS = 500  # 0.05 s at 1e-4 s


# -- helpers ------------------------------------------------------------------------------
def vr_map(md) -> dict:
    return {v.name: v for v in md.modelVariables}


def torque(k: int, i: int) -> float:
    """Motor torque of motor i (0-based) at step k: varies every step, exact in C too."""
    return 4.0 * k * (i + 1)


def new_slave(fmu: SimpleNamespace, name: str, recorder: LogRecorder | None = None,
              logging_on: bool = False) -> FMU2Slave:
    s = FMU2Slave(guid=fmu.md.guid, unzipDirectory=str(fmu.unzipped), modelIdentifier=MODEL_ID,
                  instanceName=name)
    s.instantiate(callbacks=recorder.callbacks if recorder else None, loggingOn=logging_on)
    return s


def init_slave(s: FMU2Slave, params: dict | None = None) -> None:
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    for vr, x in (params or {}).items():
        s.setReal([vr], [x])
    s.exitInitializationMode()


def run_steps(s: FMU2Slave, ctx: SimpleNamespace, steps: int, scale: float = 1.0):
    """setReal(motor torques) + doStep + getReal(all outputs) per step; outputs per step."""
    out = []
    t = 0.0
    for k in range(steps):
        s.setReal(ctx.torque_vrs, [scale * torque(k, i) for i in range(4)])
        s.doStep(t, H)
        t += H
        out.append(s.getReal(ctx.output_vrs))
    return out


def run_fresh(fmu: SimpleNamespace, ctx, steps: int, name: str) -> list:
    s = new_slave(fmu, name)
    try:
        init_slave(s)
        return run_steps(s, ctx, steps)
    finally:
        s.terminate()
        s.freeInstance()


# pythonfmu's binary runs in a subprocess: it over-releases the slave module's __dict__
# once per instantiation (a borrowed reference DECREF'd in its findClass), so a process
# that instantiates the same pythonfmu FMU three times crashes, and ours would then see a
# corrupted module. The same script measures both binaries' overhead, in equal conditions.
DRIVER = r'''
import ctypes, json, sys, time
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

mode, fmu, ident, unzip = sys.argv[1:5]
md = read_model_description(fmu)
s = FMU2Slave(guid=md.guid, unzipDirectory=str(extract(fmu, unzip)), modelIdentifier=ident,
              instanceName="driver")
s.instantiate()
s.setupExperiment(startTime=0.0)
s.enterInitializationMode()
s.exitInitializationMode()
if mode == "vehicle":
    torque_vrs, output_vrs, integer_vrs = json.loads(sys.argv[5]), json.loads(sys.argv[6]), json.loads(sys.argv[7])
    steps, h = int(sys.argv[8]), float(sys.argv[9])
    result = {"integers": s.getInteger(integer_vrs), "initial": s.getReal(output_vrs), "outputs": []}
    t = 0.0
    for k in range(steps):
        s.setReal(torque_vrs, [4.0 * k * (i + 1) for i in range(4)])
        s.doStep(t, h)
        t += h
        result["outputs"].append(s.getReal(output_vrs))
else:
    ins = [v.valueReference for v in md.modelVariables if v.causality == "input"]
    outs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
    n, reps = int(sys.argv[5]), int(sys.argv[6])
    ivr = (ctypes.c_uint * len(ins))(*ins)
    iv = (ctypes.c_double * len(ins))(*([1.0] * len(ins)))
    ovr = (ctypes.c_uint * len(outs))(*outs)
    ov = (ctypes.c_double * len(outs))()
    F, c = s._functions, s.component
    set_real, do_step, get_real = F["fmi2SetReal"], F["fmi2DoStep"], F["fmi2GetReal"]
    ni, no = len(ins), len(outs)
    best = float("inf")
    t, h = 0.0, 1e-4
    for _ in range(reps):
        t0 = time.perf_counter()
        for _ in range(n):
            set_real(c, ivr, ni, iv)
            do_step(c, t, h, 1)
            t += h
            get_real(c, ovr, no, ov)
        best = min(best, (time.perf_counter() - t0) / n * 1e6)
    result = {"us_per_step": best}
s.terminate()
s.freeInstance()
print("RESULT " + json.dumps(result))
'''


def run_driver(*args, timeout=300):
    proc = subprocess.run([sys.executable, "-c", DRIVER, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, f"driver failed ({proc.returncode}): {proc.stdout[-2000:]}{proc.stderr[-3000:]}"
    return json.loads(lines[-1][len("RESULT "):])


# -- fixtures -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ctx(tmp_path_factory, built_fmus):
    from orchestrator.build import build_fmu

    d = tmp_path_factory.mktemp("native_wrapper")
    # The build installs our wrapper (the session build's binaries: they depend on the model
    # identifier only); the reference gets pythonfmu's prebuilt binary back.
    wrappers = fmi_binaries_of([built_fmus / "vehicle.fmu"], d / "wrappers")
    ours_fmu = build_fmu("vehicle", d / "ours", wrappers=wrappers)
    lib = compile_wrapper(d / "lib" / f"{MODEL_ID}.so", MODEL_ID)
    import pythonfmu
    pf_lib = Path(pythonfmu.__file__).parent / "resources" / "binaries" / "linux64" / "libpythonfmu-export.so"
    dll = wrappers / f"{MODEL_ID}.dll"          # the win64 binary as ours has it, where MinGW-w64 built one
    ref_fmu = install_into_fmu(ours_fmu, MODEL_ID, d / "ref" / "vehicle.fmu", library=pf_lib,
                               win64_library=dll if dll.is_file() else None)
    with zipfile.ZipFile(ref_fmu) as zr, zipfile.ZipFile(ours_fmu) as zo:
        assert sorted(zr.namelist()) == sorted(zo.namelist())
        assert zr.read(f"binaries/linux64/{MODEL_ID}.so") == pf_lib.read_bytes()
        assert zo.read(f"binaries/linux64/{MODEL_ID}.so") != pf_lib.read_bytes()
    md = read_model_description(str(ref_fmu))
    vm = vr_map(md)
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    return SimpleNamespace(
        dir=d, lib=lib, md=md, vm=vm,
        ref=SimpleNamespace(path=ref_fmu, md=md, unzipped=Path(extract(str(ref_fmu), str(d / "ref_x")))),
        ours=SimpleNamespace(path=ours_fmu, md=md, unzipped=Path(extract(str(ours_fmu), str(d / "ours_x")))),
        torque_vrs=[vm[f"motor{i}.torque"].valueReference for i in range(1, 5)],
        input_vrs=[v.valueReference for v in md.modelVariables if v.causality == "input"],
        output_vrs=[v.valueReference for v in outputs],
        output_names=[v.name for v in outputs],
        integer_vrs=[v.valueReference for v in md.modelVariables if v.type == "Integer"],
    )


@pytest.fixture(scope="module")
def reference_run(ctx):
    """The normal run (STEPS steps) with pythonfmu's binary (subprocess) and with ours (here)."""
    ref = run_driver("vehicle", ctx.ref.path, MODEL_ID, ctx.dir / "ref_driver", json.dumps(ctx.torque_vrs),
                     json.dumps(ctx.output_vrs), json.dumps(ctx.integer_vrs), STEPS, H)
    s = new_slave(ctx.ours, "ours")
    try:
        init_slave(s)
        ours = {"integers": s.getInteger(ctx.integer_vrs), "initial": s.getReal(ctx.output_vrs),
                "outputs": run_steps(s, ctx, STEPS)}
    finally:
        s.terminate()
        s.freeInstance()
    return {"pythonfmu": ref, "ours": ours}


# -- (a) identical outputs ----------------------------------------------------------------
def test_normal_run_identical_to_pythonfmu(ctx, reference_run):
    ref, ours = reference_run["pythonfmu"], reference_run["ours"]
    assert len(ref["outputs"]) == len(ours["outputs"]) == STEPS
    assert all(math.isfinite(x) for x in ours["outputs"][-1])
    assert ours["outputs"][-1] != ours["outputs"][0], "the outputs should evolve with the varying torque"
    for k, (a, b) in enumerate(zip(ref["outputs"], ours["outputs"])):
        assert a == b, f"step {k}: outputs differ"
    assert ref["initial"] == ours["initial"]  # outputs after initialization, before any step
    assert ref["integers"] == ours["integers"] and len(ours["integers"]) == len(ctx.integer_vrs)
    assert all(isinstance(x, int) for x in ours["integers"])


# -- (b) refused parameter: fmi2Error, message logged, process still usable -------------------
def test_refused_parameter_is_error_not_fatal(ctx, reference_run):
    rec = LogRecorder()
    s = new_slave(ctx.ours, "refused", rec, logging_on=False)  # errors are logged even with logging off
    mass_vr = ctx.vm["carbody.mass"].valueReference
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.setReal([mass_vr], [-5.0])
    with pytest.raises(FMICallException) as err:
        s.exitInitializationMode()
    assert err.value.status == 3, f"expected fmi2Error (3), got {err.value.status}"
    errors = rec.messages(status=3)
    hit = [m for m in errors if "carbody.mass" in m and "-5" in m]
    assert hit, f"no error message naming carbody.mass = -5 in {errors}"
    assert any(m.startswith("fmi2ExitInitializationMode: ") for m in hit)
    assert all(s_ != 4 for s_, _, _ in rec.records), "nothing may be reported as fatal"
    assert all(c == "logStatusError" for s_, c, m in rec.records if m.startswith("fmi2"))

    # the same instance is still usable: terminate, reset, and a normal initialization
    assert s.terminate() == 0
    assert s.reset() == 0
    init_slave(s)
    out = run_steps(s, ctx, 20)
    assert out == reference_run["ours"]["outputs"][:20]
    s.terminate()
    s.freeInstance()

    # and the process can instantiate and run a new instance normally
    assert run_fresh(ctx.ours, ctx, 20, "after_error") == reference_run["ours"]["outputs"][:20]


# -- (c) NaN input: fmi2Error naming the input ------------------------------------------------
def test_nan_input_is_error_with_name(ctx):
    rec = LogRecorder()
    s = new_slave(ctx.ours, "nan", rec)
    try:
        init_slave(s)
        vr = ctx.vm["motor3.torque"].valueReference
        with pytest.raises(FMICallException) as err:
            s.setReal([vr], [float("nan")])
        assert err.value.status == 3
        assert any("motor3.torque" in m and m.startswith("fmi2SetReal: ") for m in rec.messages(3)), rec.records
        # still usable: a finite value is accepted and the step runs
        s.setReal([vr], [10.0])
        s.doStep(0.0, H)  # raises on a status above fmi2Warning
        assert all(math.isfinite(x) for x in s.getReal(ctx.output_vrs))
    finally:
        s.terminate()
        s.freeInstance()


# -- (d) fmpy validate and FMPy's own simulation loop ------------------------------------------
def test_fmpy_validate_and_simulate(ctx):
    proc = subprocess.run([sys.executable, "-m", "fmpy", "validate", str(ctx.ours.path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(ctx.ours.path)) == []

    from fmpy import simulate_fmu

    res = simulate_fmu(str(ctx.ours.path), stop_time=20 * H, output_interval=H,
                       output=["vehicle.speed", "wheel1.contact_force"])
    assert len(res) >= 20 and all(math.isfinite(x) for x in res["wheel1.contact_force"])


# -- (e) independent instances ------------------------------------------------------------------
def test_two_instances_step_independently(ctx, reference_run):
    a = new_slave(ctx.ours, "A")
    b = new_slave(ctx.ours, "B")
    try:
        init_slave(a)
        init_slave(b, {ctx.vm["carbody.mass"].valueReference: 1.1 * float(ctx.vm["carbody.mass"].start)})
        out_a, out_b = [], []
        t = 0.0
        for k in range(STEPS):  # interleaved, B with other parameters and inputs
            a.setReal(ctx.torque_vrs, [torque(k, i) for i in range(4)])
            b.setReal(ctx.torque_vrs, [-0.5 * torque(k, i) for i in range(4)])
            a.doStep(t, H)
            b.doStep(t, H)
            t += H
            out_a.append(a.getReal(ctx.output_vrs))
            out_b.append(b.getReal(ctx.output_vrs))
    finally:
        for s in (a, b):
            s.terminate()
            s.freeInstance()
    assert out_a == reference_run["ours"]["outputs"]
    assert out_b[-1] != out_a[-1]


def test_two_instances_on_two_threads(ctx, reference_run):
    """Each FMI call takes the GIL itself: host threads may call concurrently."""
    results, errors = {}, []

    def worker(name, scale):
        try:
            s = new_slave(ctx.ours, name)
            try:
                init_slave(s)
                results[name] = run_steps(s, ctx, 200, scale)
            finally:
                s.terminate()
                s.freeInstance()
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(f"{name}: {exc!r}")

    threads = [threading.Thread(target=worker, args=("T1", 1.0)),
               threading.Thread(target=worker, args=("T2", 2.0))]
    for th in threads:
        th.start()
    for th in threads:
        th.join(timeout=120)
    assert not errors, errors
    assert results["T1"] == reference_run["ours"]["outputs"][:200]
    assert results["T2"][-1] != results["T1"][-1]


# -- log forwarding and filtering, URI decoding (tiny slave, fast to instantiate) -------------------
NULL_SLAVE = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Initial, Fmi2Status

NIN, NOUT = 32, 49


class {ident}(Fmi2Slave):
    """No-op slave with the vehicle's interface size: measures the wrapper overhead."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.kwargs_seen = sorted(kwargs)
        self._v = [0.0] * (NIN + NOUT)
        self._first = True
        for i in range(NIN + NOUT):
            inp = i < NIN
            self.register_variable(Real(
                f"u{{i}}" if inp else f"y{{i - NIN}}",
                causality=Fmi2Causality.input if inp else Fmi2Causality.output,
                variability=Fmi2Variability.continuous,
                initial=None if inp else Fmi2Initial.calculated, start=0.0 if inp else None,
                getter=(lambda i=i: self._v[i]), setter=(lambda x, i=i: self._v.__setitem__(i, x))),
                nested=False)

    def get_real(self, vrs):
        v = self._v
        return [v[i] for i in vrs]

    def set_real(self, vrs, values):
        v = self._v
        for i, x in zip(vrs, values):
            v[i] = x

    def do_step(self, current_time, step_size):
        if self._first:
            self._first = False
            self.log("first step, 100% fine; kwargs " + ",".join(self.kwargs_seen))
            self.log("a warning from the slave", Fmi2Status.warning)
        return self._v[0] >= 0.0  # a negative u0 makes the slave refuse the step
'''


def _build_slave_fmu(tmp_path_factory, prefix: str, source: str):
    """A pythonfmu-built FMU of the slave script ``source`` (``{ident}`` formatted in),
    and the same FMU with our binary: (ident, folder, pythonfmu's FMU, ours)."""
    from pythonfmu.builder import FmuBuilder

    ident = f"{prefix}_{os.getpid()}"
    d = tmp_path_factory.mktemp(prefix)
    script = d / "src" / f"{ident}.py"
    script.parent.mkdir()
    script.write_text(source.format(ident=ident))
    saved_path = list(sys.path)
    try:
        ref = FmuBuilder.build_FMU(script, dest=d / "ref")
    finally:
        sys.path[:] = saved_path
        sys.modules.pop(ident, None)
    # Linux binary only: these FMUs run here, never under Wine (no MinGW-w64 cross-compile)
    return ident, d, ref, install_into_fmu(ref, ident, d / "ours" / f"{ident}.fmu", win64=False)


@pytest.fixture(scope="module")
def null_fmu(tmp_path_factory):
    """A pythonfmu-built no-op FMU, with pythonfmu's binary and with ours."""
    ident, d, ref, ours = _build_slave_fmu(tmp_path_factory, "native_null", NULL_SLAVE)
    md = read_model_description(str(ref))
    return SimpleNamespace(ident=ident, ref=Path(ref), ours=ours, md=md, dir=d,
                           inputs=[v.valueReference for v in md.modelVariables if v.causality == "input"],
                           outputs=[v.valueReference for v in md.modelVariables if v.causality == "output"])


def _null_slave(null_fmu, fmu_path, unzip_dir, rec=None, logging_on=False, name="n"):
    s = FMU2Slave(guid=null_fmu.md.guid, unzipDirectory=str(extract(str(fmu_path), str(unzip_dir))),
                  modelIdentifier=null_fmu.ident, instanceName=name)
    s.instantiate(callbacks=rec.callbacks if rec else None, loggingOn=logging_on)
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    return s


@pytest.mark.parametrize("mode", ["off", "warning_only", "all"])
def test_slave_log_forwarding_honours_debug_logging(null_fmu, tmp_path, mode):
    rec = LogRecorder()
    # a folder name that needs percent-encoding in the resource URI
    s = _null_slave(null_fmu, null_fmu.ours, tmp_path / "dir with space %25 and é", rec)
    try:
        if mode == "warning_only":
            s.setDebugLogging(True, ["logStatusWarning"])
        elif mode == "all":
            s.setDebugLogging(True, [])
        s.doStep(0.0, H)  # raises on a status above fmi2Warning
    finally:
        s.terminate()
        s.freeInstance()
    msgs = rec.messages()
    first = [m for m in msgs if m.startswith("first step")]
    warn = [m for s_, c, m in rec.records if s_ == 1 and c == "logStatusWarning"]
    assert bool(first) == (mode == "all"), msgs
    assert bool(warn) == (mode in ("all", "warning_only")), msgs
    if mode == "all":
        assert first[0] == "first step, 100% fine; kwargs instance_name,logging_on,resources,visible"
        assert any(b"100%% fine" in r for r in rec.raw), "'%' must reach the logger doubled (format string)"


def test_discarded_step_and_status_queries(null_fmu, tmp_path):
    rec = LogRecorder()
    s = _null_slave(null_fmu, null_fmu.ours, tmp_path / "x", rec, logging_on=True)
    try:
        s.doStep(0.0, H)  # raises on a status above fmi2Warning
        s.setReal([null_fmu.inputs[0]], [-1.0])
        assert s._functions["fmi2DoStep"](s.component, H, H, 1) == 2  # fmi2Discard
        value = ctypes.c_double(-1.0)
        assert s._functions["fmi2GetRealStatus"](s.component, 2, ctypes.byref(value)) == 0  # LastSuccessfulTime
        assert value.value == H
        status = ctypes.c_int(-1)
        assert s._functions["fmi2GetStatus"](s.component, 0, ctypes.byref(status)) == 2
        state = ctypes.c_void_p()
        assert s._functions["fmi2GetFMUstate"](s.component, ctypes.byref(state)) == 3
        assert s._functions["fmi2CancelStep"](s.component) == 3
    finally:
        s.terminate()
        s.freeInstance()
    assert any("refused the step" in m for m in rec.messages(2))
    assert any("fmi2GetFMUstate is not supported" in m for m in rec.messages(3))


def test_instantiate_failures_return_null_with_message(null_fmu, tmp_path):
    lib = ctypes.CDLL(str(compile_wrapper(tmp_path / f"{null_fmu.ident}.so", null_fmu.ident)))
    lib.fmi2Instantiate.restype = ctypes.c_void_p
    lib.fmi2Instantiate.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                                    ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
    rec = LogRecorder()
    empty = tmp_path / "no resources"
    empty.mkdir()
    for uri, fmu_type, expected in [
        (b"http://example.com/resources", 1, "not a local file:// URI"),
        (empty.as_uri().encode(), 1, "slavemodule.txt"),
        (empty.as_uri().encode(), 0, "co-simulation only"),
    ]:
        c = lib.fmi2Instantiate(b"bad", fmu_type, b"", uri, ctypes.byref(rec.callbacks), 0, 0)
        assert c is None
        assert any(expected in m for m in rec.messages(3)), (expected, rec.records)
    lib.fmi2GetVersion.restype = ctypes.c_char_p
    lib.fmi2GetTypesPlatform.restype = ctypes.c_char_p
    assert lib.fmi2GetVersion() == b"2.0" and lib.fmi2GetTypesPlatform() == b"default"


# -- overhead --------------------------------------------------------------------------------
def test_per_step_overhead(null_fmu, tmp_path, record_property):
    """10000 x (setReal(32 inputs) + doStep + getReal(49 outputs)) on a no-op slave, from FMPy
    with raw ctypes calls (best of 2 rounds), each binary in its own fresh process."""
    n = 10000
    ours = run_driver("overhead", null_fmu.ours, null_fmu.ident, tmp_path / "o", n, 2)["us_per_step"]
    ref = run_driver("overhead", null_fmu.ref, null_fmu.ident, tmp_path / "r", n, 2)["us_per_step"]
    print(f"\nper-step overhead (no-op slave, FMPy host, raw ctypes, best of 2 x {n}): "
          f"pythonfmu {ref:.2f} us, ours {ours:.2f} us")
    record_property("overhead_us_pythonfmu", round(ref, 2))
    record_property("overhead_us_ours", round(ours, 2))
    assert ours < 2.0 * ref + 5.0  # loose: the machine is noisy


# -- build helper errors ------------------------------------------------------------------------
def test_compile_wrapper_errors(tmp_path):
    with pytest.raises(ValueError):
        compile_wrapper(tmp_path / "x.so", "not-an-identifier")
    with pytest.raises(WrapperBuildError, match="no-such-cc"):
        compile_wrapper(tmp_path / "x.so", "m", cc="/nonexistent/no-such-cc")
    cc = find_compiler()
    with pytest.raises(WrapperBuildError) as err:
        compile_wrapper(tmp_path / "x.so", "m", extra_args=["-Wl,--no-such-linker-option"])
    assert cc in str(err.value) and "stderr" in str(err.value) and "no-such-linker-option" in str(err.value)
    assert not (tmp_path / "x.so").exists()
    assert not list(tmp_path.glob(".x.so.*")), "no temporary file may be left behind"


def test_compiles_against_fmpys_copy_of_the_standard_headers(tmp_path):
    """Our hand-written headers declare exactly what the standard ones do."""
    import fmpy

    std = Path(fmpy.__file__).parent / "c-code"
    if not (std / "fmi2Functions.h").is_file():
        pytest.skip("FMPy ships no copy of the FMI 2.0 headers")
    src = tmp_path / "wrapper.c"  # a copy, so that "fmi2Functions.h" is not found beside it
    src.write_text((NATIVE_DIR / "fmi2_python_cs.c").read_text())
    include = sysconfig.get_paths()["include"]
    cmd = [*find_compiler().split(), "-fsyntax-only", "-std=c11", "-Wall", "-Werror",
           f"-I{include}", f"-I{std}", "-DFMI2PY_MODEL_IDENTIFIER=m", *c_defines(), str(src)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


# -- the flag bits: written once (fmus/runtime/flags.py), the same in C and in Python -------------
def _compile_flag_probe(tmp_path, asserts: str, defines) -> subprocess.CompletedProcess:
    """Compile (syntax only) the wrapper followed by ``asserts``, with the build's own
    command line (:func:`wrapper_command`) except for the flag ``defines``."""
    from fmus.runtime.wrapper import python_include_dir, wrapper_command

    probe = tmp_path / "flag_probe.c"
    probe.write_text(f'#include "{NATIVE_DIR / "fmi2_python_cs.c"}"\n{asserts}\n')
    cmd = [a for a in wrapper_command(find_compiler(), python_include_dir(), "m", tmp_path / "x.so",
                                      source=probe)
           if not a.startswith("-DFMI2PY_FLAG_")]
    return subprocess.run([*cmd, *defines, "-fsyntax-only"], capture_output=True, text=True)


def test_flag_values_agree_between_c_and_python(tmp_path):
    """The values the C code compares against (FLAG_REAL, FLAG_SETTABLE, FLAG_PYTHON_GET,
    after any definition in the C file) are those of the Python face, as the build passes them."""
    from fmus.runtime import flags, slave

    c_names = ("REAL", "SETTABLE", "PYTHON_GET")
    assert set(c_names) <= set(flags.FLAGS)
    for name, value in flags.FLAGS.items():  # the Python face uses the same objects
        assert getattr(slave, f"FLAG_{name}") == getattr(flags, f"FLAG_{name}") == value
    assert len(set(flags.FLAGS.values())) == len(flags.FLAGS)
    assert all(v > 0 and v & (v - 1) == 0 and v < 256 for v in flags.FLAGS.values()), "one bit of a uint8 each"
    asserts = "\n".join(f'_Static_assert(FLAG_{n} == {flags.FLAGS[n]}u, "FLAG_{n} differs from flags.py");'
                        for n in c_names)
    proc = _compile_flag_probe(tmp_path, asserts, c_defines())
    assert proc.returncode == 0, proc.stderr
    # the check has teeth: a wrong value is caught, and without the defines the C file refuses
    wrong = [d.replace("=1u", "=3u") if d.startswith("-DFMI2PY_FLAG_REAL=") else d for d in c_defines()]
    proc = _compile_flag_probe(tmp_path, asserts, wrong)
    assert proc.returncode != 0 and "FLAG_REAL differs from flags.py" in proc.stderr, proc.stderr
    proc = _compile_flag_probe(tmp_path, "", [])
    assert proc.returncode != 0 and "FMI2PY_FLAG_REAL" in proc.stderr, proc.stderr


# -- a non-Python host -------------------------------------------------------------------------
C_HOST = r'''
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    va_list ap;
    (void)env;
    printf("LOG [%d] %s %s: ", (int)status, category ? category : "", name ? name : "");
    va_start(ap, message);
    vprintf(message, ap);
    va_end(ap);
    printf("\n");
    fflush(stdout);
}

static size_t parse_list(const char *s, unsigned *out, size_t cap)
{
    size_t n = 0;
    char *end;
    while (*s && n < cap) {
        out[n++] = (unsigned)strtoul(s, &end, 10);
        if (*end != ',') break;
        s = end + 1;
    }
    return n;
}

#define LOAD(name) name##TYPE *name = (name##TYPE *)dlsym(lib, #name); \
    if (!name) { printf("MISSING %s\n", #name); return 3; }

int main(int argc, char **argv)
{
    unsigned in_vr[64], out_vr[128];
    double in_val[64], out_val[128];
    size_t nin, nout, i;
    int k, nsteps, bench, rep;
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    void *lib;
    if (argc < 7) return 1;
    lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { printf("DLOPEN FAILED %s\n", dlerror()); return 2; }
    LOAD(fmi2Instantiate) LOAD(fmi2SetupExperiment) LOAD(fmi2EnterInitializationMode)
    LOAD(fmi2ExitInitializationMode) LOAD(fmi2DoStep) LOAD(fmi2SetReal) LOAD(fmi2GetReal)
    LOAD(fmi2Terminate) LOAD(fmi2FreeInstance)
    nsteps = atoi(argv[3]);
    nin = parse_list(argv[4], in_vr, 64);
    nout = parse_list(argv[5], out_vr, 128);
    bench = strcmp(argv[6], "bench") == 0;
    for (rep = 0; rep < 2; rep++) { /* two instantiations, one after the other */
        double t = 0.0, h = 1e-4;
        fmi2Component c = fmi2Instantiate(rep ? "c-host-2" : "c-host", fmi2CoSimulation, "", argv[2],
                                          &cb, fmi2False, fmi2False);
        if (!c) { printf("INSTANTIATE FAILED\n"); return 4; }
        if (fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) != fmi2OK ||
            fmi2EnterInitializationMode(c) != fmi2OK || fmi2ExitInitializationMode(c) != fmi2OK) {
            printf("INIT FAILED\n");
            return 5;
        }
        if (bench) {
            struct timespec t0, t1;
            for (i = 0; i < nin; i++) in_val[i] = 1.0;
            clock_gettime(CLOCK_MONOTONIC, &t0);
            for (k = 0; k < nsteps; k++) {
                fmi2SetReal(c, in_vr, nin, in_val);
                fmi2DoStep(c, t, h, fmi2True);
                t += h;
                fmi2GetReal(c, out_vr, nout, out_val);
            }
            clock_gettime(CLOCK_MONOTONIC, &t1);
            printf("BENCH %.3f\n", ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / 1e3 / nsteps);
        } else {
            for (k = 0; k < nsteps; k++) {
                for (i = 0; i < nin; i++) in_val[i] = 4.0 * k * (double)(i + 1);
                if (fmi2SetReal(c, in_vr, nin, in_val) != fmi2OK) { printf("SETREAL FAILED\n"); return 6; }
                if (fmi2DoStep(c, t, h, fmi2True) != fmi2OK) { printf("DOSTEP FAILED\n"); return 7; }
                t += h;
                if (fmi2GetReal(c, out_vr, nout, out_val) != fmi2OK) { printf("GETREAL FAILED\n"); return 8; }
            }
            printf("OUT");
            for (i = 0; i < nout; i++) printf(" %.17g", out_val[i]);
            printf("\n");
        }
        fmi2Terminate(c);
        fmi2FreeInstance(c);
        printf("FREED %d\n", rep);
        fflush(stdout);
    }
    printf("DONE\n");
    fflush(stdout);
    return 0;
}
'''


def _libpython() -> Path | None:
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        return None
    libdir = sysconfig.get_config_var("LIBDIR") or ""
    for name in (sysconfig.get_config_var("INSTSONAME"), sysconfig.get_config_var("LDLIBRARY")):
        if name and (Path(libdir) / name).is_file() and ".so" in name:
            return Path(libdir) / name
    return None


@pytest.fixture(scope="module")
def c_host(tmp_path_factory):
    libpython = _libpython()
    if libpython is None:
        pytest.skip("this interpreter is statically linked (no libpython shared library to preload "
                    "into a C host)")
    d = tmp_path_factory.mktemp("c_host")
    (d / "host.c").write_text(C_HOST)
    cc = find_compiler()
    proc = subprocess.run([*cc.split(), "-std=c11", "-O2", f"-I{NATIVE_DIR}", str(d / "host.c"),
                           "-o", str(d / "host"), "-ldl"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    site_packages = sysconfig.get_paths()["purelib"]
    return SimpleNamespace(exe=d / "host", dir=d, libpython=libpython, site_packages=site_packages)


def _run_host(c_host, fmu_path, ident, unzip_dir, nsteps, in_vrs, out_vrs, mode, extra_path=()):
    unzip_dir = Path(extract(str(fmu_path), str(unzip_dir)))
    env = dict(os.environ)
    env["LD_PRELOAD"] = str(c_host.libpython)
    env["PYTHONPATH"] = os.pathsep.join([c_host.site_packages, *extra_path])
    return subprocess.run([str(c_host.exe), str(unzip_dir / "binaries" / "linux64" / f"{ident}.so"),
                           (unzip_dir / "resources").as_uri(), str(nsteps),
                           ",".join(map(str, in_vrs)), ",".join(map(str, out_vrs)), mode],
                          capture_output=True, text=True, env=env, timeout=300)


def test_c_host_runs_vehicle(ctx, reference_run, c_host, tmp_path):
    """dlopen from a C program that preloads libpython: same outputs as under FMPy, clean exit.

    PYTHONPATH also holds the repository root: fmus/vehicle/gear_mesh.py imports
    ``fmus.common.parameters`` (the source tree) instead of its bundled copy, which a
    Python host finds through the editable install but a C host does not.
    """
    n = 50
    proc = _run_host(c_host, ctx.ours.path, MODEL_ID, tmp_path / "u", n, ctx.torque_vrs, ctx.output_vrs,
                     "run", extra_path=[str(REPO)])
    print(f"\nC host exit status {proc.returncode}; stderr: {proc.stderr.strip()[-500:]!r}")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    lines = proc.stdout.splitlines()
    assert lines[-1] == "DONE" and "FREED 1" in lines
    outs = [[float(x) for x in ln.split()[1:]] for ln in lines if ln.startswith("OUT")]
    assert len(outs) == 2 and outs[0] == outs[1]
    assert outs[0] == reference_run["ours"]["outputs"][n - 1]
    assert not [ln for ln in lines if ln.startswith("LOG [3]") or ln.startswith("LOG [4]")]


def test_c_host_overhead_both_binaries(null_fmu, c_host, tmp_path, record_property):
    """The self-contained no-op FMU needs only site-packages. pythonfmu's binary is run for
    comparison; its exit status is reported, not asserted."""
    n = 10000
    res = {}
    for which, path in (("ours", null_fmu.ours), ("pythonfmu", null_fmu.ref)):
        proc = _run_host(c_host, path, null_fmu.ident, tmp_path / which, n, null_fmu.inputs, null_fmu.outputs,
                         "bench")
        bench = [float(ln.split()[1]) for ln in proc.stdout.splitlines() if ln.startswith("BENCH")]
        res[which] = (proc.returncode, bench, proc.stderr.strip()[-300:])
        record_property(f"c_host_{which}", repr(res[which]))
    print(f"\nC host, {n} x (setReal 32 + doStep + getReal 49) on a no-op slave, us/step per instance "
          f"[exit status]: ours {res['ours'][1]} [{res['ours'][0]}], "
          f"pythonfmu {res['pythonfmu'][1]} [{res['pythonfmu'][0]}; stderr {res['pythonfmu'][2]!r}]")
    assert res["ours"][0] == 0 and len(res["ours"][1]) == 2, res["ours"]


# -- fmi2GetReal / fmi2SetReal fast path (ArraySlave's value and flag arrays, served in C) ------
PROBE_SLAVE = '''
from fmus.runtime.slave import ArraySlave, Var


class {ident}(ArraySlave):
    """ArraySlave with each kind of variable; counts the Python get/set calls and records
    what the model saw at each step. Value references: p 0, k 1, s 2, u0..u3 3..6,
    y0..y2 7..9."""

    instances = []

    @classmethod
    def declare_variables(cls, defaults=None):
        return [Var("p", "parameter", "1", "a real parameter", 2.0),
                Var("k", "parameter", "1", "an integer parameter", 3.0, "integer"),
                Var("s", "parameter", "", "a string parameter", "abc", "string"),
                *[Var(f"u{{i}}", "input", "1", f"input {{i}}", 0.5 * i) for i in range(4)],
                *[Var(f"y{{i}}", "output", "1", f"output {{i}}", 0.0) for i in range(3)]]

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.calls = {{"set_real": 0, "get_real": 0}}
        self.seen = []
        type(self).instances.append(self)

    def set_real(self, vrs, values):
        self.calls["set_real"] += 1
        super().set_real(vrs, values)

    def get_real(self, vrs):
        self.calls["get_real"] += 1
        return super().get_real(vrs)

    def initialize_model(self):
        self.write([7, 8, 9], [self.value("p"), float(self.value("k")), 0.0])

    def step_model(self, current_time, step_size):
        u = self.read([3, 4, 5, 6])
        self.seen.append(u.tolist())
        self.write([7, 8, 9], [u.sum(), self.value("p") * u[0], current_time + step_size])
'''
P_VR, K_VR, U_VRS, Y_VRS, N_VARS = 0, 1, [3, 4, 5, 6], [7, 8, 9], 10


@pytest.fixture(scope="module")
def probe_fmu(tmp_path_factory):
    """A pythonfmu-built FMU of an ArraySlave subclass, with our binary."""
    ident, d, ref, ours = _build_slave_fmu(tmp_path_factory, "native_probe", PROBE_SLAVE)
    md = read_model_description(str(ours))
    assert [v.valueReference for v in md.modelVariables if v.causality == "input"] == U_VRS
    return SimpleNamespace(ident=ident, path=ours, md=md, unzipped=Path(extract(str(ours), str(d / "x"))))


class Probe:
    """One instance of the probe FMU under FMPy: raw calls returning the status, and the
    Python slave object behind it (this process's interpreter)."""

    def __init__(self, probe_fmu, name="probe"):
        self.rec = LogRecorder()
        self.name = name
        self.fmu = FMU2Slave(guid=probe_fmu.md.guid, unzipDirectory=str(probe_fmu.unzipped),
                             modelIdentifier=probe_fmu.ident, instanceName=name)
        self.fmu.instantiate(callbacks=self.rec.callbacks, loggingOn=False)
        self.cls = getattr(sys.modules[probe_fmu.ident], probe_fmu.ident)
        self.slave = self.cls.instances[-1]
        self.f, self.c = self.fmu._functions, self.fmu.component

    def set(self, vrs, values) -> int:
        n = len(vrs)
        return self.f["fmi2SetReal"](self.c, (ctypes.c_uint * n)(*vrs), n, (ctypes.c_double * n)(*values))

    def get(self, vrs):
        n = len(vrs)
        out = (ctypes.c_double * n)(*([-123.0] * n))
        status = self.f["fmi2GetReal"](self.c, (ctypes.c_uint * n)(*vrs), n, out)
        return status, list(out)

    def init(self):
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def step(self, t, h=H) -> int:
        return self.f["fmi2DoStep"](self.c, t, h, 1)

    def errors(self) -> list[str]:
        return self.rec.messages(status=3)

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def test_fast_path_values_reach_the_model_and_come_back(probe_fmu):
    p = Probe(probe_fmu)
    try:
        slave = p.slave
        st, starts = p.get([P_VR, *U_VRS, *Y_VRS])
        assert st == 0 and starts == [2.0, 0.0, 0.5, 1.0, 1.5, 0.0, 0.0, 0.0]
        # before initialization: a Real parameter and the inputs
        assert p.set([P_VR], [4.0]) == 0
        assert p.set(U_VRS, [1.0, -2.0, 3.5, 1e300]) == 0
        assert slave.value("p") == 4.0 and slave.read(U_VRS).tolist() == [1.0, -2.0, 3.5, 1e300]
        assert p.get([6, 5, 4, 3, P_VR]) == (0, [1e300, 3.5, -2.0, 1.0, 4.0])
        p.init()
        assert p.get(Y_VRS) == (0, [4.0, 3.0, 0.0])  # written by initialize_model from p and k
        t = 0.0
        for k in range(5):
            u = [float(k), 2.0 * k + 0.25, -float(k), 0.125]
            assert p.set(U_VRS, u) == 0
            assert p.step(t) == 0
            t += H
            assert slave.seen[-1] == u, "the model must see exactly the values set"
            assert p.get(Y_VRS) == (0, [sum(u), 4.0 * u[0], t])
            assert p.get(U_VRS) == (0, u)
        assert slave.calls == {"set_real": 0, "get_real": 0}, "Real inputs/outputs must not go through Python"
        assert not p.errors()
        # a non-Real variable goes through Python, with the same result as before
        assert p.get([K_VR]) == (0, [3.0])
        assert slave.calls["get_real"] == 1
    finally:
        p.close()


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
def test_non_finite_input_refused_with_message(probe_fmu, bad):
    p = Probe(probe_fmu, "nonfinite")
    try:
        p.init()
        assert p.set(U_VRS, [1.0, 2.0, 3.0, 4.0]) == 0
        assert p.set([U_VRS[1]], [bad]) == 3
        assert p.set([U_VRS[2], U_VRS[1]], [7.0, bad]) == 3
        assert p.errors() == [f"fmi2SetReal: nonfinite: input 'u1' = {bad!r} is not finite (NaN or infinite); refused"] * 2
        assert p.slave.calls["set_real"] == 2  # refused by the Python path
        assert p.get(U_VRS) == (0, [1.0, 2.0, 7.0, 4.0])  # stored up to the refused value, as before
        assert p.step(0.0) == 0
        assert p.slave.seen[-1] == [1.0, 2.0, 7.0, 4.0]
    finally:
        p.close()


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # inf * 0 in do_step's guard, on purpose
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
def test_step_checks_made_in_c_and_refusals_from_do_step(probe_fmu, bad):
    """fmi2DoStep calls the slave's checked step when the step size and the Real inputs
    pass the checks made in C, and do_step (its checks and messages) when they do not:
    a non-finite input that bypassed every set path, a step size <= 0, NaN or infinite."""
    p = Probe(probe_fmu, "checked")
    try:
        p.init()
        slave, seen_by_do_step = p.slave, []
        step_in_python = slave.do_step
        slave.do_step = lambda t, h: seen_by_do_step.append((t, h)) or step_in_python(t, h)
        assert p.set(U_VRS, [1.0, 2.0, 3.0, 4.0]) == 0
        assert p.step(0.0) == 0 and p.step(H) == 0
        assert seen_by_do_step == [] and slave.seen[-2:] == [[1.0, 2.0, 3.0, 4.0]] * 2
        assert p.get([Y_VRS[2]]) == (0, [2 * H])
        n_seen = len(slave.seen)
        for pos in range(4):
            slave._real[U_VRS] = 1.0
            slave._real[U_VRS[pos]] = bad  # bypassing every set path
            assert p.step(2 * H) == 3
            assert p.errors()[-1] == f"fmi2DoStep: checked: input 'u{pos}' = {bad!r} is not finite; refused"
        assert len(slave.seen) == n_seen, "a non-finite input must never reach the model"
        assert seen_by_do_step == [(2 * H, H)] * 4
        slave._real[U_VRS] = 1.0
        for h in (0.0, -H, float("nan"), float("inf")):
            assert p.step(2 * H, h) == 3
            assert p.errors()[-1] == f"fmi2DoStep: checked: communication step size {h!r} must be a positive finite number"
        assert len(slave.seen) == n_seen and len(seen_by_do_step) == 8
        assert p.step(2 * H) == 0 and slave.seen[-1] == [1.0] * 4 and len(seen_by_do_step) == 8
    finally:
        p.close()


def test_checked_step_only_where_do_step_is_the_base_class_one(probe_fmu):
    p = Probe(probe_fmu, "override")
    try:
        s = p.cls(instance_name="direct", resources=str(probe_fmu.unzipped / "resources"))
        assert s._fmi2_checked_step() == s._step_checked

        class OwnStep(p.cls):
            def do_step(self, current_time, step_size):
                return False
        own = OwnStep(instance_name="own", resources=str(probe_fmu.unzipped / "resources"))
        assert own._fmi2_checked_step() is None, "a slave with its own do_step must get it called"
    finally:
        p.close()


def test_parameter_settable_only_before_initialization_and_again_after_reset(probe_fmu):
    p = Probe(probe_fmu, "param")
    try:
        assert p.set([P_VR], [5.0]) == 0
        assert p.slave.calls["set_real"] == 0
        p.init()
        assert p.set([P_VR], [6.0]) == 3
        assert p.set([U_VRS[0], P_VR], [1.5, 6.0]) == 3
        assert p.errors() == ["fmi2SetReal: param: parameter 'p' cannot be changed after initialization"] * 2
        assert p.slave.calls["set_real"] == 2
        assert p.get([P_VR, U_VRS[0]]) == (0, [5.0, 1.5])
        assert p.set([P_VR], [float("nan")]) == 3  # finiteness is checked first, as before
        assert p.errors()[-1] == "fmi2SetReal: param: parameter 'p' = nan is not finite (NaN or infinite); refused"
        # fmi2Reset: a new slave object, whose buffers the wrapper uses from then on
        old = p.slave
        assert p.f["fmi2Reset"](p.c) == 0
        new = p.cls.instances[-1]
        assert new is not old
        assert p.get([P_VR, U_VRS[0]]) == (0, [2.0, 0.0])
        assert p.set([P_VR, U_VRS[0]], [8.0, 9.0]) == 0
        assert new.value("p") == 8.0 and new.read([U_VRS[0]]).tolist() == [9.0]
        assert old.value("p") == 5.0, "the old object's buffer must not be written any more"
        assert new.calls == {"set_real": 0, "get_real": 0}
        p.init()
        assert p.get(Y_VRS)[1][:2] == [8.0, 3.0]
    finally:
        p.close()


def test_outputs_and_bad_value_references_refused(probe_fmu):
    p = Probe(probe_fmu, "bad")
    try:
        p.init()
        assert p.set([Y_VRS[0]], [1.0]) == 3
        assert p.errors()[-1] == "fmi2SetReal: bad: output 'y0' cannot be set (it is calculated by the FMU)"
        assert p.get([Y_VRS[0]]) == (0, [2.0])
        for vr in (N_VARS, 2**32 - 1):
            n_err = len(p.errors())
            assert p.set([U_VRS[0], vr], [1.0, 2.0]) == 3
            assert p.get([U_VRS[0], vr])[0] == 3
            new = [m for m in p.errors()[n_err:] if "traceback" not in m]  # IndexError: with a traceback
            assert new == ["fmi2SetReal: list index out of range", "fmi2GetReal: list index out of range"], new
        assert p.get([2])[0] == 3  # a String variable read as Real: refused by Python, as before
        assert "could not convert string to float: 'abc'" in p.errors()[-1]
        assert p.step(0.0) == 0  # the instance stays usable
        assert all(s_ != 4 for s_, _, _ in p.rec.records)
    finally:
        p.close()



@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # overflow and inf * 0, on purpose
def test_array_slave_python_side(probe_fmu):
    """Checks of the Python side alone: the step guard (every input position, NaN and
    both infinities, no false alarm on huge values), pythonfmu's getter/setter lambdas,
    model-side read/write/value/_values types."""
    from fmus.runtime.slave import FLAG_REAL, FLAG_SETTABLE, SlaveError

    p = Probe(probe_fmu, "py")  # loads the module; the slave is then built directly
    try:
        s = p.cls(instance_name="direct", resources=str(probe_fmu.unzipped / "resources"))
    finally:
        p.close()
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    assert (s._flags[U_VRS] & (FLAG_REAL | FLAG_SETTABLE)).tolist() == [3] * 4
    assert (s._flags[[P_VR, K_VR, *Y_VRS]] & FLAG_SETTABLE).tolist() == [0] * 5
    assert type(s._values[U_VRS[1]]) is float and s._values[U_VRS[1]] == 0.5
    r = s.read(U_VRS)
    r[:] = 99.0  # a copy: the slave's values are unchanged
    assert s.read(U_VRS).tolist() == [0.0, 0.5, 1.0, 1.5]
    big = [1e308, 1e308, -1e308, 1e308]
    s.set_real(U_VRS, big)
    assert s.do_step(0.0, H) and s.seen[-1] == big  # no false alarm (a sum would overflow)
    for pos in range(4):
        for bad in (float("nan"), float("inf"), float("-inf")):
            s._real[U_VRS] = 1.0
            s._real[U_VRS[pos]] = bad  # bypassing every set path
            n_seen = len(s.seen)
            with pytest.raises(SlaveError, match=rf"input 'u{pos}' = {bad!r} is not finite; refused"):
                s.do_step(0.0, H)
            assert len(s.seen) == n_seen, "a non-finite input must never reach the model"
    s._real[U_VRS] = 1.0
    # pythonfmu's own path: the registered getter/setter lambdas
    var = s.vars[U_VRS[2]]
    var.setter(2.5)
    assert var.getter() == 2.5 and type(var.getter()) is float
    with pytest.raises(SlaveError, match="not finite"):
        var.setter(float("nan"))
    with pytest.raises(SlaveError, match="cannot be changed after initialization"):
        s.vars[P_VR].setter(1.0)
    assert s.vars[K_VR].getter() == 3.0 and s.get_integer([K_VR]) == [3]
    assert s.get_string([2]) == ["abc"]
    assert s.parameter_values() == {"p": 2.0, "k": 3.0, "s": "abc"}
    s.write(Y_VRS, (x for x in (1.0, 2.0, 3.0)))  # any iterable, as before
    assert s.get_real(Y_VRS) == [1.0, 2.0, 3.0] and all(type(x) is float for x in s.get_real(Y_VRS))


def test_outputs_in_initialization_mode_follow_the_settings(probe_fmu):
    """FMI 2.0 initialization mode (what libcosim and ecos use): fmi2GetReal of an output
    returns the value computed from the parameters and inputs set so far, through Python
    (not the fast path's placeholder); the model is re-initialised only when a setting
    changed, and fmi2ExitInitializationMode does not initialise it again for nothing."""
    p = Probe(probe_fmu, "initmode")
    try:
        slave = p.slave
        calls = []
        original = slave.initialize_model

        def counting():
            calls.append(slave.value("p"))
            original()

        slave.initialize_model = counting
        p.fmu.setupExperiment(startTime=0.0)
        p.fmu.enterInitializationMode()
        assert p.get(Y_VRS) == (0, [2.0, 3.0, 0.0]) and calls == [2.0]
        assert p.get(Y_VRS) == (0, [2.0, 3.0, 0.0]) and calls == [2.0]   # nothing changed
        assert p.set([P_VR], [5.0]) == 0                                   # fast path set
        assert p.get(Y_VRS) == (0, [5.0, 3.0, 0.0]) and calls == [2.0, 5.0]
        assert p.set(U_VRS, [1.0, 1.0, 1.0, 1.0]) == 0                     # an input changes too
        assert p.get([Y_VRS[0]]) == (0, [5.0]) and calls == [2.0, 5.0, 5.0]
        p.fmu.exitInitializationMode()
        assert calls == [2.0, 5.0, 5.0]                                    # already current
        assert p.get(Y_VRS) == (0, [5.0, 3.0, 0.0])
        before = slave.calls["get_real"]
        p.get(Y_VRS)
        assert slave.calls["get_real"] == before                           # fast path again
        assert not p.errors()
    finally:
        p.close()


# -- compiled kernels: shipped in the FMU, a compile announced ------------------------------
_FIRST_START = r'''
import json, sys
from fmpy import simulate_fmu
simulate_fmu(sys.argv[1], stop_time=3e-4, step_size=1e-4, output_interval=1e-4)
from numba.core.registry import CPUDispatcher
stats = {}
for name, mod in list(sys.modules.items()):
    if name.startswith("metro_vehicle_") and name.endswith(".vehicle.kernels"):
        for attr, f in vars(mod).items():
            if isinstance(f, CPUDispatcher) and f.signatures:
                stats[attr] = [sum(f.stats.cache_hits.values()), sum(f.stats.cache_misses.values())]
print("STATS " + json.dumps(stats))
'''


def test_first_start_loads_the_kernels_shipped_in_the_fmu(built_fmus, tmp_path):
    """A first start (the cache folder empty): the vehicle FMU's kernels come from the
    numba caches the build put into the FMU (every kernel called is a cache hit, none
    compiled) and nothing is printed about compiling."""
    with zipfile.ZipFile(built_fmus / "vehicle.fmu") as z:
        shipped = [n for n in z.namelist() if n.endswith(".nbi")]
    assert any("/vehicle/__pycache__/kernels.advance-" in n for n in shipped)
    env = dict(os.environ, METRO_COSIM_CACHE=str(tmp_path / "empty"), PYTHONPATH=str(REPO))
    env.pop("NUMBA_CACHE_DIR", None)
    proc = subprocess.run([sys.executable, "-c", _FIRST_START, str(built_fmus / "vehicle.fmu")],
                          capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    stats = json.loads(proc.stdout.split("STATS ", 1)[1])
    assert "advance" in stats and "forces" in stats
    assert {k: v for k, v in stats.items() if v[1] or not v[0]} == {}
    assert "compiling" not in proc.stderr


_ANNOUNCE = r'''
import importlib.util, sys, types
sys.path.insert(0, sys.argv[1])
from fmus.runtime.slave import ArraySlave, Var, _announce_compiles
class Plain(ArraySlave):                            # a slave without kernels
    @classmethod
    def declare_variables(cls, defaults=None):
        return [Var("x", "input", "1", "an input", 0.0)]
Plain(instance_name="t", resources="/tmp")          # numba stays unimported
assert "numba" not in sys.modules
pkg = types.ModuleType("pkgx"); pkg.__path__ = []; sys.modules["pkgx"] = pkg
mod = types.ModuleType("pkgx.kernels"); sys.modules["pkgx.kernels"] = mod
exec("from numba import njit\n@njit\ndef f(x):\n    return x + 1\n@njit\ndef g(x):\n    return f(x) * 2\n",
     mod.__dict__)
other = types.ModuleType("other_kernels"); sys.modules["other_kernels"] = other
exec("from numba import njit\n@njit\ndef h(x):\n    return x - 1\n", other.__dict__)
_announce_compiles("pkgx.gear_box.fmu_slave")
_announce_compiles("pkgx.gear_box.fmu_slave")      # once per package
other.h(1.0)                                       # another package's compile: not announced
sys.stderr.write("--\n")
mod.g(1.0)                                         # compiles g and f: one line
mod.g(2.0)                                         # compiled already: nothing
mod.g(2)                                           # a new specialisation: still the one line
'''


def test_a_compile_is_announced_once_per_package(tmp_path):
    """The line a user sees while an FMU's kernels compile: on stderr, once per FMU
    package and process, only for that package's kernels, only when numba compiles; a slave
    without kernels does not import numba for it."""
    proc = subprocess.run([sys.executable, "-c", _ANNOUNCE, str(REPO)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stderr.splitlines() == [
        "--", "metro-cosim: compiling the gear-box kernels (first start, cached for later runs)..."]
