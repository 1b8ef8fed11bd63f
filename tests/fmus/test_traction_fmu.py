"""The traction FMU: complete model description, FMI behaviour, refusals through the logger."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from fmpy import read_model_description

from orchestrator.validate import validate_fmu

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def fmu(built_fmus):
    return built_fmus / "traction.fmu"


def test_validates_clean(fmu):
    assert validate_fmu(fmu) == []


def test_interface_and_parameters(fmu):
    md = read_model_description(str(fmu))
    assert md.coSimulation.modelIdentifier == "metro_traction"
    v = {x.name: x for x in md.modelVariables}
    for i in range(1, 5):
        assert v[f"motor{i}.rotor_speed"].causality == "input" and v[f"motor{i}.rotor_speed"].unit == "rad/s"
        assert v[f"motor{i}.torque"].causality == "output" and v[f"motor{i}.torque"].unit == "N.m"
    assert v["command"].causality == "input" and float(v["command"].start) == 1.0
    params = {n for n, x in v.items() if x.causality == "parameter"}
    assert {"traction.max_effort", "traction.knee_speed", "traction.max_speed", "traction.ramp_speed",
            "traction.ramp_start_fraction", "gear.efficiency", "gear.gear_teeth", "gear.pinion_teeth",
            "wheel.radius", "motor.torque_time_constant"} <= params
    assert float(v["traction.max_effort"].start) == 65e3
    assert "F_0" in v["traction.max_effort"].description and "Fig. 3" in v["traction.max_effort"].description
    assert all(x.unit for x in md.modelVariables if x.type == "Real")


def _run(fmu, start_values, rotor=None, steps=3, tmp=None):
    """The traction FMU alone under our master (inputs held at their start values)."""
    import tempfile

    from orchestrator.master import run_system
    from orchestrator.system import Component, System

    starts = dict(start_values)
    if rotor is not None:
        starts.update({f"motor{i}.rotor_speed": rotor for i in range(1, 5)})
    params = {k: starts.pop(k) for k in list(starts) if "." in k and not k.startswith("motor")}
    system = System("traction_alone", [Component("traction", fmu, params, starts)], stop_time=steps * 1e-3,
                    macro_step=1e-3)
    out = tempfile.mkdtemp(prefix="traction_fmu_")
    res = run_system(system, out, report=False, progress=False)
    data = res.read()
    return {k.split(".", 1)[1]: v for k, v in data.items() if k != "time"}


def test_torque_through_fmi(fmu):
    v = 10.0
    w = v / 0.42 * 107 / 20
    res = _run(fmu, {"command": 0.5}, rotor=w)
    expected = 0.5 * 65e3 * (20 / 3.6) / v * 0.42 / (4 * 107 / 20 * 0.975)
    assert res["motor4.torque"][-1] == pytest.approx(expected, rel=1e-12)
    assert res["traction.tractive_effort"][-1] == pytest.approx(0.5 * 65e3 * (20 / 3.6) / v, rel=1e-12)


def test_standstill_torque_is_the_ramp_start(fmu):
    res = _run(fmu, {})
    assert res["motor1.torque"][0] == pytest.approx(6500 * 0.42 / (4 * 5.35 * 0.975), rel=1e-12)


def test_command_out_of_range_refused_with_its_name(built_fmus):
    from orchestrator.errors import SimulationError
    from orchestrator.master import Execution
    from orchestrator.system import default_system

    system = default_system(built_fmus, rigid_rail=True, command=1.5)
    m = Execution(system)
    with pytest.raises(SimulationError, match=r"traction .*input 'command' = 1\.5 is outside -1\.\.1"):
        m.initialize()
    m.close()


def test_parameter_change_through_fmi(fmu):
    res = _run(fmu, {"traction.max_effort": 80e3, "gear.efficiency": 1.0})
    assert res["motor1.torque"][0] == pytest.approx(8000 * 0.42 / (4 * 5.35), rel=1e-12)
    assert math.isfinite(res["motor1.torque"][-1])


# -- compiled kernels: shipped in the FMU, a compile announced ------------------------------
_FIRST_START = r'''
import json, sys
from fmpy import simulate_fmu
from numba.core.registry import CPUDispatcher
def stats():
    out = {}
    for name, mod in list(sys.modules.items()):
        if name.startswith("metro_traction_") and name.endswith(".traction.kernels"):
            for attr, f in vars(mod).items():
                if isinstance(f, CPUDispatcher) and f.signatures:
                    out[attr] = [sum(f.stats.cache_hits.values()), sum(f.stats.cache_misses.values())]
    return out
res = simulate_fmu(sys.argv[1], stop_time=3e-4, step_size=1e-4, output_interval=1e-4)
common = stats()
# full braking at 1.2 m/s, below the fade: the friction brake and its modelled cylinder
brake = simulate_fmu(sys.argv[1], stop_time=0.01, step_size=1e-4, output_interval=1e-3,
                     start_values={"command": -1.0, **{f"motor{i}.rotor_speed": 15.0 for i in range(1, 5)}})
print("STATS " + json.dumps({"kernels": common, "torque": float(res["motor1.torque"][-1]), "all": stats(),
                             "estimate": float(brake["traction.friction_brake_estimate"][-1])}))
'''


def _first_start(fmu, cache):
    env = dict(os.environ, METRO_COSIM_CACHE=str(cache), PYTHONPATH=str(REPO))
    env.pop("NUMBA_CACHE_DIR", None)
    proc = subprocess.run([sys.executable, "-c", _FIRST_START, str(fmu)], capture_output=True, text=True,
                          env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.split("STATS ", 1)[1]), proc.stderr


#: the standstill torque of the default start (the ramp's start: f_min F_0), per motor
STANDSTILL_TORQUE = 6500 * 0.42 / (4 * 5.35 * 0.975)


def test_first_start_loads_the_kernels_shipped_in_the_fmu(fmu, tmp_path):
    """A first start (the cache folder empty): the traction FMU's kernels come from the
    numba caches the build put into the FMU (every kernel called a cache hit, none
    compiled), nothing is printed about compiling; the common run calls three of them. The
    FMU ships every kernel of the module (those its Python path calls, e.g. while the brake
    cylinder is modelled, too: compiled at build time as callees of these three)."""
    from numba.core.registry import CPUDispatcher

    from fmus.traction import kernels

    with zipfile.ZipFile(fmu) as z:
        shipped = {n.rsplit("/", 1)[1].split(".")[1].rsplit("-", 1)[0] for n in z.namelist()
                   if n.endswith(".nbi") and "/traction/__pycache__/kernels." in n}
    assert shipped == {name for name, f in vars(kernels).items() if isinstance(f, CPUDispatcher)}
    res, stderr = _first_start(fmu, tmp_path / "empty")
    assert res["torque"] == pytest.approx(STANDSTILL_TORQUE, rel=1e-12)
    assert set(res["kernels"]) == {"initialize", "pack_outputs", "step_values"}
    # braking with the cylinder modelled (Python between two compiled calls): loaded too
    assert res["estimate"] > 0.0 and {"advance_common", "advance_torque"} <= set(res["all"])
    assert {k: v for k, v in res["all"].items() if v[1] or not v[0]} == {}
    assert "compiling" not in stderr


def test_first_start_without_shipped_kernels_announces_the_compile(fmu, tmp_path):
    """The same FMU without its numba caches: the kernels compile at the first start, and
    the user is told so once, on stderr."""
    bare = tmp_path / "traction.fmu"
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(bare, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            if not item.filename.endswith((".nbi", ".nbc")):
                dst.writestr(item, src.read(item.filename))
    res, stderr = _first_start(bare, tmp_path / "empty")
    assert res["torque"] == pytest.approx(STANDSTILL_TORQUE, rel=1e-12)
    assert all(v[1] >= 1 for v in res["all"].values()), res
    assert [line for line in stderr.splitlines() if "compiling" in line] == [
        "metro-cosim: compiling the traction kernels (first start, cached for later runs)..."]
