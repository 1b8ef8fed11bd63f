"""The external electrical drive ``drive.fmu`` (C, no Python inside), driven by FMPy.

Checks: both standard checkers, a complete model description whose traction defaults are
those of fmus.traction.parameters (read at build time), a binary without Python that a C
host runs, the torque step against the current-loop design, the steady-state torque
against the traction characteristic, the voltage and current limits against the steady-
state physics (fmus.drive.design), refusals (parameters, inputs, GUID, states), any
communication step, independent instances, FMU state, torque ripple, fmpy.simulate_fmu
with an input file, and a short coupled run with the vehicle under our orchestrator.
"""
from __future__ import annotations

import ctypes
import math
import shutil
import subprocess
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="drive.fmu is built for linux64")

from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402

from fmus.drive import design  # noqa: E402
from fmus.drive.build import DriveBuildError, build_drive_fmu  # noqa: E402
from fmus.traction.model import TractionModel  # noqa: E402
from fmus.traction.parameters import TRACTION_PARAMETERS  # noqa: E402
from tests.support.fmi import LogRecorder  # noqa: E402

KMH = 1.0 / 3.6
MOTORS = range(1, 5)


# -- helpers ------------------------------------------------------------------------------
@dataclass
class Built:
    path: Path
    md: object
    unzipped: Path

    @property
    def vars(self) -> dict:
        return {v.name: v for v in self.md.modelVariables}

    def vr(self, name: str) -> int:
        return self.vars[name].valueReference


def _built(path: Path, unzip: Path) -> Built:
    return Built(path, read_model_description(str(path)), Path(extract(str(path), str(unzip))))


@pytest.fixture(scope="module")
def drive(built_fmus, tmp_path_factory) -> Built:
    """A copy of the session's drive.fmu (build_drive_fmu with its defaults, as `metro-cosim
    build` makes it), extracted."""
    out = tmp_path_factory.mktemp("drive")
    fmu = shutil.copy2(built_fmus / "drive.fmu", out / "drive.fmu")
    return _built(Path(fmu), out / "unzipped")


class Drive:
    """One FMPy instance of the drive FMU with name-based set/get."""

    def __init__(self, b: Built, name="drive", params=None, rotor=0.0, command=0.0, recorder=None,
                 initialize=True):
        self.b = b
        self.rec = recorder or LogRecorder()
        self.s = FMU2Slave(guid=b.md.guid, unzipDirectory=str(b.unzipped), modelIdentifier="metro_drive",
                           instanceName=name)
        self.s.instantiate(callbacks=self.rec.callbacks)
        self.t = 0.0
        self.s.setupExperiment(startTime=0.0)
        self.s.enterInitializationMode()
        self.set_params(params or {})
        self.set_rotor(rotor)
        self.set("command", command)
        if initialize:
            self.s.exitInitializationMode()

    def set_params(self, params: dict):
        for name, value in params.items():
            if self.b.vars[name].type == "Integer":
                self.s.setInteger([self.b.vr(name)], [int(value)])
            else:
                self.s.setReal([self.b.vr(name)], [float(value)])

    def set(self, name, value):
        self.s.setReal([self.b.vr(name)], [float(value)])

    def set_rotor(self, w):
        ws = list(w) if np.ndim(w) else [float(w)] * 4
        self.s.setReal([self.b.vr(f"motor{i}.rotor_speed") for i in MOTORS], ws)

    def get(self, *names):
        vals = self.s.getReal([self.b.vr(n) for n in names])
        return vals[0] if len(names) == 1 else vals

    def step(self, dt):
        self.s.doStep(self.t, dt)
        self.t += dt

    def run(self, duration, dt, names):
        n = int(round(duration / dt))
        out = np.empty((n + 1, len(names) + 1))
        out[0] = [self.t, *self.s.getReal([self.b.vr(x) for x in names])]
        for k in range(1, n + 1):
            self.step(dt)
            out[k] = [self.t, *self.s.getReal([self.b.vr(x) for x in names])]
        return out

    def close(self):
        self.s.terminate()
        self.s.freeInstance()


def rotor_for(speed_ms: float) -> float:
    return design.rotor_speed_for(None, speed_ms)


def crossing(t, y, level):
    """First time y reaches ``level`` (linear interpolation between samples)."""
    i = int(np.argmax(y >= level))
    assert i > 0 and y[i] >= level
    return t[i - 1] + (level - y[i - 1]) / (y[i] - y[i - 1]) * (t[i] - t[i - 1])


# -- compliance and the model description ------------------------------------------------------
def test_both_checkers_report_no_problem(drive):
    from orchestrator.validate import fmutool_check, validate_fmu

    assert validate_fmu(drive.path) == []
    assert fmutool_check(drive.path) == []


def test_model_description_is_complete(drive):
    md = drive.md
    assert md.fmiVersion == "2.0" and md.coSimulation.modelIdentifier == "metro_drive"
    assert md.coSimulation.canHandleVariableCommunicationStepSize
    v = drive.vars
    for i in MOTORS:  # the traction interface (fmus/common/interface.py): rad/s in, N.m out
        assert (v[f"motor{i}.rotor_speed"].causality, v[f"motor{i}.rotor_speed"].unit) == ("input", "rad/s")
        assert (v[f"motor{i}.torque"].causality, v[f"motor{i}.torque"].unit) == ("output", "N.m")
    assert v["command"].causality == "input" and v["command"].unit == "1" and float(v["command"].start) == 1.0
    root = ET.fromstring(zipfile.ZipFile(drive.path).read("modelDescription.xml"))
    units = {u.get("name") for u in root.iter("Unit")}
    for sv in root.iter("ScalarVariable"):
        assert sv.get("description") and sv.get("causality") and sv.get("variability"), sv.get("name")
        typ = sv[0]
        if typ.tag == "Real":
            assert typ.get("unit") in units, sv.get("name")
        if sv.get("causality") == "parameter":
            assert (sv.get("variability"), sv.get("initial")) == ("fixed", "exact")
            assert typ.get("start") is not None
        if sv.get("causality") == "output":
            assert sv.get("initial") == "calculated"
    outputs = [i + 1 for i, x in enumerate(md.modelVariables) if x.causality == "output"]
    ms = root.find("ModelStructure")
    assert [int(u.get("index")) for u in ms.find("Outputs")] == outputs
    assert [int(u.get("index")) for u in ms.find("InitialUnknowns")] == outputs
    de = root.find("DefaultExperiment")
    assert float(de.get("stopTime")) == 7.0 and float(de.get("stepSize")) == 1e-4
    # every drive parameter is documented with its source
    for name in ("motor.stator_resistance", "motor.rotor_resistance", "motor.magnetizing_inductance",
                 "motor.rated_rotor_flux", "motor.current_limit", "inverter.dc_link_voltage",
                 "drive.current_bandwidth", "solver.step", "drive.torque_ripple_amplitude"):
        assert v[name].causality == "parameter" and "Source:" in v[name].description, name
    assert v["motor.pole_pairs"].type == "Integer" and int(v["motor.pole_pairs"].start) == 2
    assert {"sources/drive.c", "sources/metro_drive_variables.h"} <= set(zipfile.ZipFile(drive.path).namelist())


def test_traction_defaults_come_from_the_traction_module(drive):
    v = drive.vars
    for p in TRACTION_PARAMETERS:
        if p.name == "motor.torque_time_constant":  # the drive's torque dynamics is its current loop
            assert p.name not in v
            continue
        assert v[p.name].causality == "parameter"
        assert float(v[p.name].start) == float(p.default), p.name
        assert p.full_description == v[p.name].description


def test_defaults_are_read_at_build_time(tmp_path, monkeypatch, drive):
    import dataclasses

    import fmus.traction.parameters as tp

    changed = tuple(dataclasses.replace(p, default=70e3) if p.name == "traction.max_effort" else p
                    for p in tp.TRACTION_PARAMETERS)
    monkeypatch.setattr(tp, "TRACTION_PARAMETERS", changed)
    b = _built(build_drive_fmu(tmp_path), tmp_path / "u")
    assert float(b.vars["traction.max_effort"].start) == 70e3
    assert b.md.guid != drive.md.guid
    # the compiled start value is the new default too
    d = Drive(b, rotor=rotor_for(10 * KMH), command=1.0)
    assert d.get("motor1.torque") == pytest.approx(70e3 * 0.42 / (4 * 5.35 * 0.975), rel=1e-9)
    d.close()
    # defaults given to the builder are checked like the FMU checks them
    with pytest.raises(DriveBuildError, match=r"motor\.stator_resistance' = -1"):
        build_drive_fmu(tmp_path, tmp_path / "bad.fmu", {"motor.stator_resistance": -1})


def test_binary_has_no_python_and_runs_in_a_c_host(drive, tmp_path):
    so = drive.unzipped / "binaries" / "linux64" / "metro_drive.so"
    ldd = subprocess.run(["ldd", str(so)], capture_output=True, text=True).stdout
    assert "python" not in ldd.lower()
    syms = subprocess.run(["nm", "-D", str(so)], capture_output=True, text=True).stdout.split("\n")
    undefined = [s.split()[-1] for s in syms if " U " in s]
    assert not [s for s in undefined if s.startswith("Py") or s.startswith("_Py")]
    defined = {s.split()[-1] for s in syms if " T " in s}
    assert all(s.startswith("fmi2") for s in defined) and len(defined) == 34
    host = tmp_path / "host.c"
    host.write_text(r'''
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include "fmi2Functions.h"
static void logger(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c, fmi2String m, ...) {
    printf("log %d %s\n", (int)s, m);
}
int main(int argc, char **argv) {
    void *h = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!h) { printf("dlopen: %s\n", dlerror()); return 1; }
    fmi2InstantiateTYPE *inst = (fmi2InstantiateTYPE *)dlsym(h, "fmi2Instantiate");
    fmi2SetRealTYPE *setr = (fmi2SetRealTYPE *)dlsym(h, "fmi2SetReal");
    fmi2GetRealTYPE *getr = (fmi2GetRealTYPE *)dlsym(h, "fmi2GetReal");
    fmi2DoStepTYPE *step = (fmi2DoStepTYPE *)dlsym(h, "fmi2DoStep");
    fmi2EnterInitializationModeTYPE *enter = (fmi2EnterInitializationModeTYPE *)dlsym(h, "fmi2EnterInitializationMode");
    fmi2ExitInitializationModeTYPE *exit_ = (fmi2ExitInitializationModeTYPE *)dlsym(h, "fmi2ExitInitializationMode");
    fmi2FreeInstanceTYPE *fr = (fmi2FreeInstanceTYPE *)dlsym(h, "fmi2FreeInstance");
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = inst("c_host", fmi2CoSimulation, argv[2], "", &cb, fmi2False, fmi2False);
    if (!c) return 2;
    fmi2ValueReference vr_w[4], vr_c = (fmi2ValueReference)atoi(argv[4]), vr_t = (fmi2ValueReference)atoi(argv[5]);
    double w[4], cmd = 1.0, t = 0.0, torque = 0.0;
    for (int i = 0; i < 4; i++) { vr_w[i] = (fmi2ValueReference)atoi(argv[6 + i]); w[i] = atof(argv[3]); }
    enter(c); setr(c, vr_w, 4, w); setr(c, &vr_c, 1, &cmd);
    if (exit_(c) != fmi2OK) return 3;
    for (int k = 0; k < 100; k++) { if (step(c, t, 1e-4, fmi2True) != fmi2OK) return 4; t += 1e-4; }
    getr(c, &vr_t, 1, &torque);
    printf("torque %.12g\n", torque);
    fr(c);
    return 0;
}
''')
    from fmus.runtime.wrapper import HERE as NATIVE_DIR

    exe = tmp_path / "host"
    subprocess.run(["gcc", "-std=c11", "-O1", f"-I{NATIVE_DIR}", str(host), "-o", str(exe), "-ldl"], check=True)
    w = rotor_for(10 * KMH)
    args = [str(exe), str(so), drive.md.guid, repr(w), str(drive.vr("command")), str(drive.vr("motor1.torque"))]
    args += [str(drive.vr(f"motor{i}.rotor_speed")) for i in MOTORS]
    out = subprocess.run(args, capture_output=True, text=True, timeout=60, env={"PATH": "/usr/bin:/bin"})
    assert out.returncode == 0, out.stdout + out.stderr
    torque = float(out.stdout.split("torque")[1])
    assert torque == pytest.approx(65e3 * 0.42 / (4 * 5.35 * 0.975), rel=1e-6)


# -- dynamics and steady state ----------------------------------------------------------------------
@pytest.mark.parametrize("bandwidth, command, kmh", [(100.0, 1.0, 10.0), (250.0, 0.5, 5.0), (50.0, 1.0, 30.0)])
def test_torque_step_follows_the_current_loop_design(drive, bandwidth, command, kmh):
    params = {"drive.current_bandwidth": bandwidth}
    d = Drive(drive, params=params, rotor=rotor_for(kmh * KMH), command=0.0)
    assert d.get("motor1.torque") == pytest.approx(0.0, abs=1e-9)
    d.set("command", command)
    res = d.run(0.05, 2e-5, ["motor1.torque", "motor4.torque", "motor1.rotor_flux"])
    d.close()
    t, torque = res[:, 0], res[:, 1]
    final = torque[-1]
    demand = design.torque_demand(None, kmh * KMH, command)
    assert final == pytest.approx(demand, rel=1e-6)
    rise = crossing(t, torque, 0.9 * final) - crossing(t, torque, 0.1 * final)
    loop = design.current_loop(params)
    assert rise == pytest.approx(loop["rise_time_10_90"], rel=0.30)
    assert rise == pytest.approx(loop["rise_time_10_90"], rel=0.02)  # what it actually reaches
    # first order: 63 % at one time constant, no overshoot, the flux held
    assert crossing(t, torque, (1 - math.exp(-1)) * final) == pytest.approx(loop["time_constant"], rel=0.02)
    assert torque.max() <= final * (1 + 1e-6)
    assert np.allclose(res[:, 3], 2.1, rtol=1e-6)
    assert np.array_equal(res[:, 1], res[:, 2])  # four identical drives, same inputs


@pytest.mark.parametrize("kmh", [0.0, 1.0, 10.0, 19.5, 25.0, 40.0, 55.0, 70.0, 79.0, 85.0])
def test_steady_torque_is_the_traction_characteristic(drive, kmh):
    w = rotor_for(kmh * KMH)
    ref = TractionModel()
    ref.set_inputs(rotor_speed=[w] * 4, command=1.0)
    ref.initialize()
    ref.advance(0.3)
    expected = ref.output_values()
    d = Drive(drive, rotor=w, command=0.0)
    d.set("command", 1.0)
    d.run(0.3, 1e-3, [])
    got = d.get("motor1.torque", "motor2.torque", "motor3.torque", "motor4.torque", "traction.tractive_effort",
                "traction.speed_estimate", "motor1.torque_demand")
    d.close()
    for i in range(4):
        assert got[i] == pytest.approx(expected[i], rel=0.02, abs=1e-6)
        assert got[i] == pytest.approx(expected[i], rel=1e-4, abs=1e-6)  # what it reaches
    assert got[4] == pytest.approx(expected[4], rel=1e-4, abs=1e-3)
    assert got[5] == pytest.approx(expected[5], rel=1e-12, abs=1e-12)
    assert got[6] == pytest.approx(expected[0], rel=1e-12, abs=1e-9)


def test_voltage_limit_without_field_weakening(drive):
    """At 55.5 km/h with rated flux the stator voltage reaches V_max = V_dc/sqrt(3): the torque
    is what the motor's steady-state equations give with |v_s| = V_max, well below the demand."""
    params = {"drive.field_weakening": 0}
    kmh = 55.5
    w = rotor_for(kmh * KMH)
    demand = design.torque_demand(None, kmh * KMH)
    ss = design.steady_state(params, w, demand)
    assert ss["limit"] == "voltage" and ss["torque"] < 0.85 * demand
    d = Drive(drive, params=params, rotor=w, command=0.0)
    d.set("command", 1.0)
    d.run(0.5, 1e-3, [])
    torque, volts, flux, i_q = d.get("motor1.torque", "motor1.voltage", "motor1.rotor_flux", "motor1.current_q")
    d.close()
    assert torque == pytest.approx(ss["torque"], rel=0.02)
    assert torque == pytest.approx(ss["torque"], rel=1e-4)
    assert volts == pytest.approx(1500.0 / math.sqrt(3.0), rel=1e-9)
    assert flux == pytest.approx(2.1, rel=1e-6)
    assert i_q == pytest.approx(ss["i_q"], rel=1e-4)
    # with field weakening (the default) the same speed delivers the demand
    d = Drive(drive, rotor=w, command=0.0)
    d.set("command", 1.0)
    d.run(2.0, 1e-3, [])
    assert d.get("motor1.torque") == pytest.approx(demand, rel=1e-4)
    assert d.get("motor1.voltage") < 1500.0 / math.sqrt(3.0)
    d.close()


def test_voltage_limit_in_field_weakening_at_low_dc_link_voltage(drive):
    """800 V DC link, 70 km/h: field weakening cannot keep the demand; the torque settles
    (rotor time constant 0.46 s) where |v_s| = V_max with the field-weakening flux."""
    params = {"inverter.dc_link_voltage": 800.0}
    w = rotor_for(70 * KMH)
    demand = design.torque_demand(None, 70 * KMH)
    ss = design.steady_state(params, w, demand)
    assert ss["limit"] == "voltage" and ss["torque"] < 0.9 * demand
    d = Drive(drive, params=params, rotor=w, command=0.0)
    d.set("command", 1.0)
    res = d.run(4.0, 1e-3, ["motor1.torque", "motor1.voltage"])
    flux = d.get("motor1.rotor_flux")
    d.close()
    assert res[-1, 1] == pytest.approx(ss["torque"], rel=0.02)
    assert res[-1, 1] == pytest.approx(ss["torque"], rel=1e-3)
    assert res[-1, 2] == pytest.approx(800.0 / math.sqrt(3.0), rel=1e-9)
    assert flux == pytest.approx(ss["psi_r"], rel=1e-3)
    assert np.all(res[:, 2] <= 800.0 / math.sqrt(3.0) * (1 + 1e-12))


def test_current_limit(drive):
    params = {"motor.current_limit": 150.0}
    w = rotor_for(10 * KMH)
    d = Drive(drive, params=params, rotor=w, command=0.0)
    d.set("command", 1.0)
    d.run(0.1, 1e-3, [])
    torque, i_d, i_q = d.get("motor2.torque", "motor2.current_d", "motor2.current_q")
    d.close()
    k = design.motor_constants(params)
    assert i_d == pytest.approx(2.1 / 38e-3, rel=1e-6)
    assert math.hypot(i_d, i_q) == pytest.approx(150.0, rel=1e-6)
    assert torque == pytest.approx(k["k_T"] * 2.1 * math.sqrt(150.0 ** 2 - i_d ** 2), rel=1e-6)
    assert torque < design.torque_demand(None, 10 * KMH)


def test_torque_ripple(drive):
    """a = 5 % at order 6: a line at 6 f_e of amplitude a T in the torque, mean unchanged."""
    params = {"drive.torque_ripple_amplitude": 0.05, "drive.torque_ripple_order": 6}
    w = rotor_for(20 * KMH)
    d = Drive(drive, params=params, rotor=w, command=1.0)
    dt = 1e-4
    res = d.run(0.5, dt, ["motor1.torque", "motor1.stator_frequency"])
    d.close()
    t, x = res[1:, 0], res[1:, 1]
    demand = design.torque_demand(None, 20 * KMH)
    f_e = res[-1, 2]
    assert f_e == pytest.approx(design.steady_state(None, w, demand)["omega_e"] / (2 * math.pi), rel=1e-9)
    f_r = 6 * f_e
    n_fft = 1 << 16  # zero-padded: the peak within 0.15 Hz
    spec = np.abs(np.fft.rfft((x - x.mean()) * np.hanning(x.size), n_fft))
    freqs = np.fft.rfftfreq(n_fft, dt)
    assert freqs[np.argmax(spec)] == pytest.approx(f_r, abs=0.5)
    basis = np.column_stack([np.sin(2 * np.pi * f_r * t), np.cos(2 * np.pi * f_r * t), np.ones_like(t)])
    coef = np.linalg.lstsq(basis, x, rcond=None)[0]
    assert math.hypot(coef[0], coef[1]) == pytest.approx(0.05 * demand, rel=1e-3)
    assert coef[2] == pytest.approx(demand, rel=1e-4)
    residual = x - basis @ coef
    assert np.max(np.abs(residual)) < 1e-3 * demand


# -- communication steps, instances, state -----------------------------------------------------------
def test_any_communication_step(drive):
    """Steps that are not multiples of the internal step, single internal steps, long steps:
    the same trajectory (RK4 at the step h = dt / ceil(dt / 1e-5))."""
    w = [rotor_for(12 * KMH) * f for f in (1.0, 1.01, 0.99, 1.0)]
    ref = Drive(drive, rotor=w, command=0.0)
    ref.set("command", 1.0)
    fine = ref.run(0.02, 1e-5, ["motor2.torque"])
    ref.close()
    rng = np.random.default_rng(1)
    steps = list(rng.uniform(1e-7, 3e-3, 30))
    steps = [s * 0.02 / sum(steps) for s in steps]
    d = Drive(drive, rotor=w, command=0.0)
    d.set("command", 1.0)
    for s in steps:
        d.step(s)
    assert d.t == pytest.approx(0.02, abs=1e-15)
    assert d.get("motor2.torque") == pytest.approx(fine[-1, 1], rel=1e-6)
    d.step(0.5)  # 50000 internal steps in one call
    d.step(3.3e-8)  # one internal step much smaller than h
    assert d.get("motor2.torque") == pytest.approx(design.torque_demand(None, 12 * KMH), rel=1e-6)
    for bad in (0.0, -1e-4, float("nan"), float("inf")):
        with pytest.raises(FMICallException):
            d.s.doStep(d.t, bad)
    with pytest.raises(FMICallException):
        d.s.doStep(d.t + 1.0, 1e-4)  # not the FMU's time
    errors = d.rec.errors()
    assert any("communication step size 0 s must be a positive finite number" in e for e in errors)
    assert any("does not match the FMU's time" in e for e in errors)
    d.step(1e-4)  # still usable
    d.close()


def test_two_instances_in_one_process_are_independent(drive, tmp_path):
    def setup(name, b=drive):
        if name == "a":
            return Drive(b, name, rotor=rotor_for(10 * KMH), command=0.0)
        return Drive(b, name, params={"motor.rotor_resistance": 0.1, "drive.torque_ripple_amplitude": 0.03},
                     rotor=rotor_for(35 * KMH), command=0.0)

    def drive_inputs(d, k):
        d.set("command", 0.5 + 0.5 * math.sin(k / 7.0))

    alone = {}
    for name in ("a", "b"):
        d = setup(name)
        vals = []
        for k in range(300):
            drive_inputs(d, k)
            d.step(1e-4)
            vals.append(d.get("motor1.torque", "motor3.current_d"))
        d.close()
        alone[name] = np.array(vals)
    a, b = setup("a"), setup("b")
    together = {"a": [], "b": []}
    for k in range(300):
        for name, d in (("a", a), ("b", b)):
            drive_inputs(d, k)
            d.step(1e-4)
            together[name].append(d.get("motor1.torque", "motor3.current_d"))
    a.close()
    b.close()
    for name in ("a", "b"):
        assert np.array_equal(np.array(together[name]), alone[name])
    assert not np.allclose(alone["a"], alone["b"])
    # two drive FMUs of different builds (other defaults) in one process
    other = _built(build_drive_fmu(tmp_path, defaults={"traction.max_effort": 50e3}), tmp_path / "u2")
    x = Drive(drive, "x", rotor=rotor_for(10 * KMH), command=1.0)
    y = Drive(other, "y", rotor=rotor_for(10 * KMH), command=1.0)
    for _ in range(10):
        x.step(1e-3)
        y.step(1e-3)
    assert x.get("motor1.torque") == pytest.approx(design.torque_demand(None, 10 * KMH), rel=1e-9)
    assert y.get("motor1.torque") == pytest.approx(
        design.torque_demand({"traction.max_effort": 50e3}, 10 * KMH), rel=1e-9)
    x.close()
    y.close()


def test_fmu_state_round_trip(drive):
    d = Drive(drive, rotor=rotor_for(15 * KMH), command=0.2)
    d.set("command", 1.0)
    d.run(0.002, 1e-4, [])
    state = d.s.getFMUstate()
    blob = d.s.serializeFMUstate(state)
    t0 = d.t
    first = d.run(0.003, 1e-4, ["motor1.torque"])
    d.s.setFMUstate(state)
    d.t = t0
    again = d.run(0.003, 1e-4, ["motor1.torque"])
    assert np.array_equal(first, again)
    restored = d.s.deSerializeFMUstate(blob)
    d.s.setFMUstate(restored)
    d.t = t0
    third = d.run(0.003, 1e-4, ["motor1.torque"])
    assert np.array_equal(first, third)
    d.s.freeFMUstate(state)
    d.s.freeFMUstate(restored)
    d.close()


def test_reset_terminate_and_free(drive):
    d = Drive(drive, params={"motor.stator_resistance": 0.2}, rotor=rotor_for(30 * KMH), command=1.0)
    d.run(0.01, 1e-3, [])
    d.s.reset()
    d.t = 0.0
    assert d.s.getReal([drive.vr("motor.stator_resistance")])[0] == 0.1  # start value again
    d.s.setupExperiment(startTime=0.0)
    d.s.enterInitializationMode()
    d.set_rotor(rotor_for(10 * KMH))
    d.set("command", 0.0)
    d.s.exitInitializationMode()
    d.set("command", 1.0)
    after_reset = d.run(0.01, 1e-3, ["motor1.torque"])
    fresh = Drive(drive, rotor=rotor_for(10 * KMH), command=0.0)
    fresh.set("command", 1.0)
    assert np.array_equal(fresh.run(0.01, 1e-3, ["motor1.torque"]), after_reset)
    fresh.close()
    d.s.terminate()
    with pytest.raises(FMICallException):
        d.s.doStep(d.t, 1e-3)
    assert any("fmi2DoStep is not allowed in state 'terminated'" in e for e in d.rec.errors())
    assert d.get("motor1.torque") == pytest.approx(after_reset[-1, 1])  # outputs readable after terminate
    d.s.freeInstance()


# -- refusals ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("name, value, message", [
    ("motor.stator_resistance", -0.1, r"parameter 'motor\.stator_resistance' = -0\.1\d*: must be > 0 Ohm"),
    ("motor.magnetizing_inductance", float("nan"), r"parameter 'motor\.magnetizing_inductance' = nan: must be finite"),
    ("inverter.dc_link_voltage", float("inf"), r"parameter 'inverter\.dc_link_voltage' = inf: must be finite"),
    ("inverter.max_modulation", 1.2, r"parameter 'inverter\.max_modulation' = 1\.2: must be <= 1\.10266; refused"),
    ("motor.pole_pairs", 0, r"parameter 'motor\.pole_pairs' = 0: must be >= 1"),
    ("traction.ramp_speed", 10.0, r"parameter 'traction\.ramp_speed' = 10: must be below traction\.knee_speed"),
    ("motor.current_limit", 50.0, r"parameter 'motor\.current_limit' = 50: must exceed the rated magnetizing "
                                  r"current psi_rn/L_m = 55\.26"),
    ("solver.step", 1e-4, r"parameter 'solver\.step' = 0\.0001: must be <= 0\.05/\(2 pi drive\.current_bandwidth\)"),
    ("gear.efficiency", 0.0, r"parameter 'gear\.efficiency' = 0: must be > 0"),
])
def test_non_physical_parameter_refused_at_exit_initialization(drive, name, value, message):
    import re

    d = Drive(drive, params={name: value}, rotor=0.0, command=1.0, initialize=False)
    with pytest.raises(FMICallException) as err:
        d.s.exitInitializationMode()
    assert err.value.status == 3  # fmi2Error, not fmi2Fatal
    assert any(re.search(message, e) for e in d.rec.errors()), d.rec.errors()
    # still in initialization mode: correct the value and go on
    default = drive.vars[name].start
    d.set_params({name: int(default) if drive.vars[name].type == "Integer" else float(default)})
    d.s.exitInitializationMode()
    d.step(1e-3)
    assert d.get("motor1.torque") == pytest.approx(design.torque_demand(None, 0.0), rel=1e-9)
    d.close()


def test_non_finite_and_out_of_range_inputs_refused(drive):
    d = Drive(drive, rotor=rotor_for(10 * KMH), command=1.0)
    d.step(1e-3)
    for name, value, text in (("motor3.rotor_speed", float("nan"), "input 'motor3.rotor_speed' = nan is not finite"),
                              ("motor1.rotor_speed", float("-inf"), "input 'motor1.rotor_speed' = -inf is not finite"),
                              ("command", float("nan"), "input 'command' = nan is not finite"),
                              ("command", 1.5, "input 'command' = 1.5 is outside 0..1")):
        with pytest.raises(FMICallException) as err:
            d.set(name, value)
        assert err.value.status == 3
        assert any(text in e for e in d.rec.errors()), (text, d.rec.errors())
    assert d.get("motor3.rotor_speed") == pytest.approx(rotor_for(10 * KMH))  # the last good value is kept
    d.step(1e-3)
    assert d.get("motor1.torque") == pytest.approx(design.torque_demand(None, 10 * KMH), rel=1e-9)
    # other misuse: outputs, fixed parameters after initialization, wrong types, unknown references
    with pytest.raises(FMICallException):
        d.set("motor1.torque", 1.0)
    with pytest.raises(FMICallException):
        d.set("motor.stator_resistance", 0.2)
    with pytest.raises(FMICallException):
        d.s.getInteger([drive.vr("motor1.torque")])
    with pytest.raises(FMICallException):
        d.s.getReal([100000])
    errs = d.rec.errors()
    assert any("'motor1.torque' is an output and cannot be set" in e for e in errs)
    assert any("parameter 'motor.stator_resistance' is fixed" in e for e in errs)
    assert any("variable 'motor1.torque' (value reference" in e and "is Real, not Integer" in e for e in errs)
    assert any("unknown value reference 100000" in e for e in errs)
    d.close()


def test_wrong_guid_and_type_refused_at_instantiation(drive):
    rec = LogRecorder()
    s = FMU2Slave(guid="not-the-guid", unzipDirectory=str(drive.unzipped), modelIdentifier="metro_drive",
                  instanceName="wrong")
    with pytest.raises(Exception, match="Failed to instantiate"):
        s.instantiate(callbacks=rec.callbacks)
    assert any("GUID 'not-the-guid' does not match" in e and drive.md.guid in e for e in rec.errors())
    lib = ctypes.CDLL(str(drive.unzipped / "binaries" / "linux64" / "metro_drive.so"))
    lib.fmi2Instantiate.restype = ctypes.c_void_p
    lib.fmi2Instantiate.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                                    ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
    rec2 = LogRecorder()
    c = lib.fmi2Instantiate(b"me", 0, drive.md.guid.encode(), b"", ctypes.addressof(rec2.callbacks), 0, 0)
    assert c is None
    assert any("supports co-simulation only" in e for e in rec2.errors())


def test_unsupported_functions_and_wrong_states(drive):
    d = Drive(drive, rotor=0.0, command=0.0, initialize=False)
    with pytest.raises(FMICallException):
        d.s.doStep(0.0, 1e-3)  # before the end of initialization
    d.s.exitInitializationMode()
    with pytest.raises(FMICallException):
        d.s.getDirectionalDerivative([drive.vr("motor1.torque")], [drive.vr("command")], [1.0])
    with pytest.raises(FMICallException):
        d.s.setRealInputDerivatives([drive.vr("command")], [1], [0.0])
    with pytest.raises(FMICallException):
        d.s.cancelStep()
    with pytest.raises(FMICallException):
        d.s.setDebugLogging(True, ["logNoSuchCategory"])
    d.s.setDebugLogging(True, ["logAll"])
    errs = d.rec.errors()
    assert any("fmi2DoStep is not allowed in state 'initialization mode'" in e for e in errs)
    assert any("fmi2GetDirectionalDerivative is not supported" in e for e in errs)
    assert any("fmi2SetRealInputDerivatives is not supported" in e for e in errs)
    assert any("fmi2CancelStep is not supported" in e for e in errs)
    assert any("unknown log category 'logNoSuchCategory'" in e for e in errs)
    d.step(1e-3)
    assert d.s.getRealStatus(2) == pytest.approx(1e-3)  # fmi2LastSuccessfulTime
    d.close()


# -- other masters ---------------------------------------------------------------------------------------
def test_simulate_fmu_with_an_input_file_of_rotor_speeds(drive, tmp_path):
    """FMPy's own master, inputs from a CSV file: rotor speeds ramping 0 -> 45 km/h in 1 s."""
    from fmpy import simulate_fmu
    from fmpy.util import read_csv

    t = np.linspace(0.0, 1.0, 101)
    w = rotor_for(45 * KMH) * t
    csv = tmp_path / "rotor_speeds.csv"
    with open(csv, "w") as f:
        f.write("time," + ",".join(f"motor{i}.rotor_speed" for i in MOTORS) + ",command\n")
        for ti, wi in zip(t, w):
            f.write(f"{float(ti)!r}," + ",".join(repr(float(wi)) for _ in MOTORS) + ",1.0\n")
    dt = 1e-3
    res = simulate_fmu(str(drive.path), stop_time=1.0, step_size=dt, output_interval=dt, input=read_csv(str(csv)),
                       output=["motor1.torque", "motor4.torque", "motor1.torque_demand", "traction.speed_estimate"])
    # the traction model stepped with the same inputs (held at their value at the start of each step)
    ref = TractionModel()
    ref.set_inputs(rotor_speed=[0.0] * 4, command=1.0)
    ref.initialize()
    expected_demand = [ref.output_values()[0]]
    for ti in res["time"][:-1]:
        ref.set_inputs(rotor_speed=[float(np.interp(ti, t, w))] * 4)
        ref.advance(dt)
        expected_demand.append(ref.output_values()[0])
    expected_demand = np.array(expected_demand)
    assert len(res) == 1001
    assert np.allclose(res["motor1.torque_demand"], expected_demand, rtol=1e-9, atol=1e-9)
    # the torque follows the demand with the current loop's first-order lag: on a ramp, the
    # demand delayed by tau = 1/alpha = 1.6 ms
    tau = design.current_loop()["time_constant"]
    delayed = np.interp(res["time"] - tau, res["time"], expected_demand)
    late = res["time"] > 0.01
    assert np.allclose(res["motor1.torque"][late], delayed[late], rtol=0.02)
    assert np.allclose(res["motor1.torque"][late], delayed[late], rtol=1e-2)  # 0.7 % at the end of the ramp
    assert np.array_equal(res["motor1.torque"], res["motor4.torque"])


def test_coupled_run_with_the_vehicle_matches_the_traction_fmu(drive, built_fmus, tmp_path):
    """0.5 s of the default scenario on a rigid rail, traction.fmu vs drive.fmu (our orchestrator)."""
    master = pytest.importorskip("orchestrator.master")
    from orchestrator.system import default_system

    fmus = built_fmus
    means = {}
    for name, source in (("traction", None), ("drive", drive.path)):
        system = default_system(fmus, traction_fmu=source, rigid_rail=True, stop_time=0.5)
        res = master.run_system(system, tmp_path / name, report=False, progress=False)
        data = res.read()
        means[name] = float(np.mean(data["traction.traction.tractive_effort"]))
        speed = data["vehicle.vehicle.speed"][-1]
        assert speed > 0.05
    assert means["drive"] == pytest.approx(means["traction"], rel=0.02)


def test_metro_cosim_run_swaps_the_drive_in(drive, built_fmus, tmp_path, capsys):
    """`metro-cosim run --traction-fmu drive.fmu`: the command line, no code change."""
    pytest.importorskip("orchestrator.commands")
    from orchestrator.cli import main

    out = tmp_path / "run"
    status = main(["run", "--traction-fmu", str(drive.path), "--fmu-dir", str(built_fmus), "--rigid-rail",
                   "--stop-time", "0.05", "--out", str(out), "--no-report", "--quiet"])
    assert status == 0
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    assert {"traction.motor1.torque", "traction.motor1.rotor_flux", "traction.inverter.dc_current"} <= set(header)
    assert "metro_drive" in (out / "fmu.log").read_text()
