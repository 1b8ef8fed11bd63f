"""FMUs loaded together in one process never share code by accident.

Every check runs in a fresh child process, as a user's script would: our FMUs run Python
inside the importing process, and what they find in ``sys.modules`` depends on what was
loaded before them (a pytest process has already imported the source tree's ``fmus`` and
the site-packages ``pythonfmu``).

* Two instances of the vehicle FMU with different parameters, a vehicle FMU built with
  other parameter defaults, the track and the traction FMU, all live in one process:
  each returns the outputs of its own model (compared in lockstep with the model
  modules) and the two vehicle FMUs ship differently named packages, each with its own
  copy of the FMU runtime (``<pkg>.runtime.slave``, not the source tree's ``fmus``).
* The bundled ``pythonfmu``: every FMU ships ``resources/pythonfmu`` under that global
  name, so the first copy imported wins for every FMU in the process. Identical copies
  are harmless; a different pythonfmu version already imported (the host's own, or
  another vendor's FMU loaded first) makes our FMU fail (pythonfmu 0.6.9 already
  imported: fmi2SetupExperiment fails, "setup_experiment() takes 2 positional arguments
  but 4 were given"). Shipping the copy under the FMU's own package
  (``<pkg>/_pythonfmu``, imports rewritten) removes the risk and works with pythonfmu's
  binary: :func:`privatize_pythonfmu` does it by hand on a built FMU, which is what
  docs/interoperability.md proposes for ``orchestrator/build.py``.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from orchestrator.build import add_kernel_caches_from, build_fmu
from tests.support.builds import fmi_binaries_of

LIGHT_MASS = 30000.0
HEAVY_MASS = 36040.0  # the default car body mass

# ---------------------------------------------------------------------------------------
# Child process: every FMU of the system loaded at once, stepped interleaved, each one
# compared in lockstep with its own model module.
_ISOLATION_CHILD = r'''
import json, math, sys, zipfile
import numpy as np
from fmpy import read_model_description, extract
from fmpy.fmi2 import FMU2Slave

args = json.loads(sys.argv[1])


class Fmu:
    def __init__(self, path, name, params):
        self.path = path
        md = read_model_description(path)
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.start = {v.name: v.start for v in md.modelVariables}
        self.inputs = [v.name for v in md.modelVariables if v.causality == "input"]
        with zipfile.ZipFile(path) as z:
            self.slave_module = z.read("resources/slavemodule.txt").decode().strip()
        self.s = FMU2Slave(guid=md.guid, unzipDirectory=extract(path),
                           modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.s.instantiate()
        self.s.setupExperiment(startTime=0.0)
        self.s.enterInitializationMode()
        if params:
            self.s.setReal([self.vr[k] for k in params], [float(x) for x in params.values()])

    def set(self, values):
        self.s.setReal([self.vr[k] for k in values], [float(x) for x in values.values()])

    def get(self, names):
        return np.array(self.s.getReal([self.vr[n] for n in names]))


def rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300)))


# 1. Instantiate everything first: all FMUs are loaded in the process at the same time.
vehicles = {name: Fmu(path, name, params) for name, path, params in args["vehicles"]}
for f in vehicles.values():   # the models start with zero inputs; the FMUs at the coupled start
    f.set({n: 0.0 for n in f.inputs})
track = Fmu(args["track"], "track", {})
traction = Fmu(args["traction"], "traction", {}) if args["traction"] else None
x0 = np.array([40.0, 37.8, 24.3, 22.1])
p0 = np.array([69825.0, 69825.0, 62000.0, 62000.0])
track.set({**{f"wheel{k}.static_load": p0[k - 1] for k in range(1, 5)},
           **{f"wheel{k}.x": x0[k - 1] for k in range(1, 5)}})
if traction is not None:
    traction.set({"command": 0.8, **{f"motor{i}.rotor_speed": 10.0 for i in range(1, 5)}})

# 2. Initialize, then the same for the models.
for f in [*vehicles.values(), track] + ([traction] if traction else []):
    f.s.exitInitializationMode()

from fmus.vehicle.model import OUTPUT_NAMES as V_OUT, VehicleModel
from fmus.track.fmu_slave import OUTPUT_NAMES as T_OUT
from fmus.track.model import TrackModel

result = {"vehicles": {}, "track": {}, "traction": None}
models = {}
for name, path, params in args["vehicles"]:
    model_params = dict(args["model_params"][name])
    m = VehicleModel(model_params)
    m.initialize()
    models[name] = m
    f = vehicles[name]
    loads = f.get([f"wheel{k}.contact_force" for k in range(1, 5)])
    result["vehicles"][name] = {
        "loads": loads.tolist(), "model_loads": m.static_wheel_loads.tolist(),
        "mass_start": f.start["carbody.mass"], "slave_module": f.slave_module}
tm = TrackModel()
tm.initialize(x0, p0)
if traction is not None:
    from fmus.traction.model import OUTPUT_NAMES as D_OUT, TractionModel
    dm = TractionModel()
    dm.set_inputs(rotor_speed=[10.0] * 4, command=0.8)
    dm.initialize()

# 3. Step all of them interleaved with different inputs; compare every output.
worst = {name: 0.0 for name in vehicles}
worst_track = worst_traction = 0.0
dt = 1e-4
for n in range(args["steps"]):
    t = n * dt
    for j, (name, f) in enumerate(vehicles.items()):
        u = {f"motor{k}.torque": 600.0 * (j + 1) + 300.0 * math.sin(40 * t + k) for k in range(1, 5)}
        f.set(u)
        f.s.doStep(t, dt)
        m = models[name]
        for key, x in u.items():
            m.set_input(key, x)
        m.advance(dt)
        worst[name] = max(worst[name], rel(f.get(V_OUT), m.output_values()))
    x = x0 + 5.0 * (t + dt)
    p = p0 * (1 + 0.05 * np.sin(200 * t + np.arange(4)))
    track.set({**{f"wheel{k}.x": x[k - 1] for k in range(1, 5)},
               **{f"wheel{k}.contact_force": p[k - 1] for k in range(1, 5)}})
    track.s.doStep(t, dt)
    tm.step(dt, x, p)
    b = np.concatenate([tm.rail_z, tm.rail_vz, tm.irregularity, tm.irregularity_rate, tm.rail_mass,
                        tm.rail_stiffness, tm.rail_damping])
    worst_track = max(worst_track, rel(track.get(T_OUT), b))
    if traction is not None:
        w = [10.0 + 50.0 * t + i for i in range(4)]
        traction.set({f"motor{i + 1}.rotor_speed": w[i] for i in range(4)})
        traction.s.doStep(t, dt)
        dm.set_inputs(rotor_speed=w)
        dm.advance(dt)
        worst_traction = max(worst_traction, rel(traction.get(D_OUT), dm.output_values()))

for name, f in vehicles.items():
    result["vehicles"][name]["worst"] = worst[name]
    result["vehicles"][name]["speed"] = float(f.get(["vehicle.speed"])[0])
    result["vehicles"][name]["force"] = float(f.get(["wheel1.contact_force"])[0])
result["track"] = {"worst": worst_track, "rail_z": track.get(["wheel1.rail_z"]).tolist()}
if traction is not None:
    result["traction"] = {"worst": worst_traction, "torque": traction.get(["motor1.torque"]).tolist()}

# 4. What the process holds: one package per FMU build, and where pythonfmu came from.
pkgs = sorted({m.split(".")[0] for m in sys.modules if m.startswith("metro_") and not m.endswith("_slave")})
result["packages"] = pkgs
result["slave_modules"] = sorted(m for m in sys.modules if m.startswith("metro_") and m.endswith("_slave")
                                 and "." not in m)
result["pythonfmu_file"] = sys.modules["pythonfmu"].__file__
bases = set()
runtime = {}
for mod in result["slave_modules"]:
    for obj in vars(sys.modules[mod]).values():
        if isinstance(obj, type):
            for b in obj.__mro__:
                if b.__name__ == "Fmi2Slave":
                    bases.add(b.__module__ + ":" + sys.modules[b.__module__].__file__)
                if b.__name__ == "ArraySlave":
                    runtime.setdefault(mod, set()).add(b.__module__)
result["fmi2slave_bases"] = sorted(bases)
result["array_slave_modules"] = {m: sorted(r) for m, r in runtime.items()}
for f in [*vehicles.values(), track] + ([traction] if traction else []):
    f.s.terminate()
    f.s.freeInstance()
print("RESULT " + json.dumps(result))
'''


def _run_child(code: str, args: dict, env: dict | None = None, timeout: float = 180) -> dict:
    out = subprocess.run([sys.executable, "-c", code, json.dumps(args)], capture_output=True, text=True,
                         timeout=timeout, env=env)
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")]
    assert lines, f"child failed (exit {out.returncode}):\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}"
    return json.loads(lines[-1][len("RESULT "):])


@pytest.fixture(scope="module")
def light_vehicle_fmu(built_fmus, tmp_path_factory):
    """A vehicle FMU built with another parameter default (carbody.mass = 30 t), shipping
    the compiled kernels of the default build (the same sources; renamed for its own
    package by :func:`orchestrator.build.add_kernel_caches_from`, so its first start
    loads them instead of compiling) and the default build's FMI binaries (they depend on
    the model identifier only: not compiled again)."""
    out = tmp_path_factory.mktemp("light")
    fmu = build_fmu("vehicle", out, defaults={"carbody.mass": LIGHT_MASS}, fmu_path=out / "vehicle_light.fmu",
                    wrappers=fmi_binaries_of([built_fmus / "vehicle.fmu"], out / "wrappers"))
    add_kernel_caches_from(fmu, built_fmus / "vehicle.fmu")
    return fmu


@pytest.fixture(scope="module")
def isolation(built_fmus, light_vehicle_fmu):
    traction = built_fmus / "traction.fmu"
    args = {
        "vehicles": [
            ["heavy", str(built_fmus / "vehicle.fmu"), {"carbody.mass": HEAVY_MASS}],
            ["light_param", str(built_fmus / "vehicle.fmu"), {"carbody.mass": LIGHT_MASS}],
            ["light_default", str(light_vehicle_fmu), {}],
        ],
        "model_params": {"heavy": {"carbody.mass": HEAVY_MASS}, "light_param": {"carbody.mass": LIGHT_MASS},
                         "light_default": {"carbody.mass": LIGHT_MASS}},
        "track": str(built_fmus / "track.fmu"),
        "traction": str(traction) if traction.is_file() else None,
        "steps": 400,
    }
    return _run_child(_ISOLATION_CHILD, args)


def test_vehicle_instances_with_different_parameters_report_their_own_static_loads(isolation):
    v = isolation["vehicles"]
    for name in ("heavy", "light_param", "light_default"):
        loads, model = v[name]["loads"], v[name]["model_loads"]
        assert max(abs(a - b) / b for a, b in zip(loads, model)) <= 1e-12, (name, loads, model)
    # 36.04 t vs 30 t car body: about 7.4 kN less per wheel, not the same numbers twice.
    assert v["heavy"]["loads"][0] - v["light_param"]["loads"][0] > 5e3
    assert v["light_param"]["loads"] == pytest.approx(v["light_default"]["loads"], rel=1e-12)


def test_light_defaults_fmu_declares_and_uses_its_own_default(isolation):
    v = isolation["vehicles"]
    assert float(v["light_default"]["mass_start"]) == LIGHT_MASS
    assert float(v["heavy"]["mass_start"]) == HEAVY_MASS  # the default build keeps its own


def test_every_fmu_returns_its_own_outputs_while_stepped_together(isolation):
    for name, v in isolation["vehicles"].items():
        assert v["worst"] <= 1e-12, name
        assert v["speed"] > 0.0, name  # it really ran
    # the three vehicles got different torques: their states differ
    speeds = sorted(v["speed"] for v in isolation["vehicles"].values())
    assert speeds[0] < speeds[1] < speeds[2]
    assert isolation["track"]["worst"] <= 1e-12
    if isolation["traction"] is not None:
        assert isolation["traction"]["worst"] <= 1e-12


def test_the_light_build_ships_the_default_builds_kernels_under_its_own_name(built_fmus, light_vehicle_fmu):
    """The kernel caches taken from the default build name the light build's package
    only (no module of the default build's package would be imported for them)."""
    def caches(fmu):
        with zipfile.ZipFile(fmu) as z:
            pkg = z.read("resources/slavemodule.txt").decode().strip()[: -len("_slave")]
            return pkg, {n.split("/", 2)[2]: z.read(n) for n in z.namelist()
                         if n.startswith(f"resources/{pkg}/") and n.endswith((".nbi", ".nbc"))}

    heavy, heavy_caches = caches(built_fmus / "vehicle.fmu")
    light, light_caches = caches(light_vehicle_fmu)
    assert heavy != light and len(light_caches) > 20
    assert set(light_caches) == set(heavy_caches)
    assert any("vehicle/__pycache__/kernels." in n for n in light_caches)
    for name, data in light_caches.items():
        assert heavy.encode() not in data, name
        assert data == heavy_caches[name].replace(heavy.encode(), light.encode()), name


def test_two_vehicle_builds_ship_differently_named_packages_both_loaded(isolation):
    heavy = isolation["vehicles"]["heavy"]["slave_module"]
    light = isolation["vehicles"]["light_default"]["slave_module"]
    assert heavy != light
    assert heavy.startswith("metro_vehicle_0_1_0_") and light.startswith("metro_vehicle_0_1_0_")
    pkg_heavy, pkg_light = heavy[: -len("_slave")], light[: -len("_slave")]
    assert {pkg_heavy, pkg_light} <= set(isolation["packages"])
    assert {heavy, light} <= set(isolation["slave_modules"])
    assert any(p.startswith("metro_track_0_1_0_") for p in isolation["packages"])


def test_every_fmu_slave_derives_from_its_own_runtime_copy(isolation):
    """The FMU runtime (fmus/runtime) ships inside each FMU's own package like the model
    code: no FMU's slave class derives from another FMU's ArraySlave or the source tree's."""
    found = isolation["array_slave_modules"]
    assert set(found) == set(isolation["slave_modules"])
    for slave_module, modules in found.items():
        assert modules == [slave_module[: -len("_slave")] + ".runtime.slave"], (slave_module, modules)


def test_bundled_pythonfmu_is_shared_only_when_identical(isolation):
    """Today the first FMU's ``resources/pythonfmu`` serves every FMU of the process (one
    Fmi2Slave base for all), harmless here since all copies are pythonfmu 0.7.0 (pinned in
    pyproject) and the outputs above are right. Built with the private copy proposed in
    docs/interoperability.md, each package has its own ``<pkg>._pythonfmu`` instead."""
    bases = isolation["fmi2slave_bases"]
    private = [b for b in bases if "._pythonfmu.fmi2slave:" in b]
    if private:
        assert len(private) == len(bases) == len(isolation["slave_modules"])
        for b in private:
            assert b.split(".", 1)[0] in isolation["packages"]
    else:
        assert len(bases) == 1 and "/resources/pythonfmu/" in bases[0], bases
        assert "/resources/pythonfmu/" in isolation["pythonfmu_file"]


# ---------------------------------------------------------------------------------------
# A different pythonfmu already imported by the host, then our FMU.
_FOREIGN_CHILD = r'''
import json, math, sys, zipfile
import numpy as np
args = json.loads(sys.argv[1])
sys.path.insert(0, args["foreign"])
import pythonfmu  # the host's own (different) pythonfmu, imported before any FMU
from fmpy import read_model_description, extract
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi1 import FMICallException
res = {"host_pythonfmu": pythonfmu.__version__, "error": None}
path = args["fmu"]
md = read_model_description(path)
vr = {v.name: v.valueReference for v in md.modelVariables}
with zipfile.ZipFile(path) as z:
    slave_module = z.read("resources/slavemodule.txt").decode().strip()
s = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier,
              instanceName="vehicle")
try:
    s.instantiate()
    mod = sys.modules[slave_module]
    cls = [o for o in vars(mod).values() if isinstance(o, type) and o.__module__ == slave_module][0]
    res["fmi2slave_module"] = [b.__module__ for b in cls.__mro__ if b.__name__ == "Fmi2Slave"][0]
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.setReal([vr["carbody.mass"]], [30000.0])
    inputs = [v.valueReference for v in md.modelVariables if v.causality == "input"]
    s.setReal(inputs, [0.0] * len(inputs))   # as the model starts (the FMU: the coupled start)
    s.exitInitializationMode()
    from fmus.vehicle.model import OUTPUT_NAMES, VehicleModel
    m = VehicleModel({"carbody.mass": 30000.0})
    m.initialize()
    worst = 0.0
    for n in range(20):
        s.setReal([vr[f"motor{k}.torque"] for k in range(1, 5)], [1500.0] * 4)
        for k in range(1, 5):
            m.set_input(f"motor{k}.torque", 1500.0)
        s.doStep(n * 1e-4, 1e-4)
        m.advance(1e-4)
        a = np.array(s.getReal([vr[o] for o in OUTPUT_NAMES]))
        b = m.output_values()
        worst = max(worst, float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300))))
    res["worst"] = worst
    res["pythonfmu_modules_from_fmu"] = sorted(
        k for k, v in sys.modules.items()
        if "pythonfmu" in k and "/resources/pythonfmu/" in (getattr(v, "__file__", None) or ""))
    s.terminate()
    s.freeInstance()
except FMICallException as exc:
    res["error"] = str(exc)
print("RESULT " + json.dumps(res))
'''

_SETUP_070 = "def setup_experiment(self, start_time: float, stop_time: Optional[float], tolerance: Optional[float]):"


def _foreign_pythonfmu(dest: Path) -> Path:
    """A copy of pythonfmu that differs from 0.7.0 the way 0.6.9 does (setup_experiment
    takes the start time only); its folder goes first on the child's sys.path."""
    import pythonfmu

    src = Path(pythonfmu.__file__).parent
    pkg = dest / "pythonfmu"
    shutil.copytree(src, pkg, ignore=shutil.ignore_patterns("__pycache__", "resources", "tests"))
    slave = pkg / "fmi2slave.py"
    text = slave.read_text()
    if _SETUP_070 not in text:
        pytest.fail("pythonfmu's Fmi2Slave.setup_experiment changed: update _SETUP_070 in this test")
    slave.write_text(text.replace(_SETUP_070, "def setup_experiment(self, start_time: float):"))
    (pkg / "_version.py").write_text('__version__ = "0.6.9+foreign-test"\n')
    return dest


_IMPORT_FROM = re.compile(rb"^([ \t]*)from[ \t]+pythonfmu(?=[ \t.])", re.M)
_IMPORT_PLAIN = re.compile(rb"^([ \t]*)import[ \t]+pythonfmu[ \t]*$", re.M)
_ANY_IMPORT = re.compile(rb"^[ \t]*(from|import)[ \t]+pythonfmu\b", re.M)


def privatize_pythonfmu(src: Path, dst: Path, binary: Path | None = None) -> str:
    """Rewrite a built FMU so its bundled pythonfmu is ``<pkg>._pythonfmu``.

    ``resources/pythonfmu/*`` moves to ``resources/<pkg>/_pythonfmu/*`` and every
    ``from pythonfmu...`` / ``import pythonfmu`` in the shipped ``.py`` files is pointed
    at it; nothing else changes (both pythonfmu's binary and ours find the slave class by
    the name ``Fmi2Slave`` in its MRO, whichever module defines it). ``binary``: a Linux
    FMI library to ship instead of the built one. Returns the package name.
    """
    with zipfile.ZipFile(src) as zin:
        slave_module = zin.read("resources/slavemodule.txt").decode().strip()
        pkg = slave_module[: -len("_slave")]
        private = f"{pkg}._pythonfmu".encode()
        with zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
            for info in zin.infolist():
                name, data = info.filename, zin.read(info.filename)
                if binary is not None and name.startswith("binaries/linux64/") and name.endswith(".so"):
                    data = binary.read_bytes()
                if name.startswith("resources/pythonfmu/"):
                    name = f"resources/{pkg}/_pythonfmu/" + name[len("resources/pythonfmu/"):]
                if name.startswith(f"resources/{pkg}/") and name.endswith(".py"):
                    data = _IMPORT_FROM.sub(rb"\1from " + private, data)
                    data = _IMPORT_PLAIN.sub(rb"\1import " + private + rb" as pythonfmu", data)
                    assert not _ANY_IMPORT.search(data), name
                zout.writestr(name, data)
    return pkg


@pytest.fixture(scope="module")
def foreign(tmp_path_factory):
    return _foreign_pythonfmu(tmp_path_factory.mktemp("foreign_pythonfmu"))


def _pythonfmu_binary() -> Path:
    import pythonfmu

    return Path(pythonfmu.__file__).parent / "resources" / "binaries" / "linux64" / "libpythonfmu-export.so"


def _swap_binary(src: Path, dst: Path, binary: Path) -> Path:
    """A copy of a built FMU with another Linux FMI library (nothing else changed)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if info.filename.startswith("binaries/linux64/") and info.filename.endswith(".so"):
                data = binary.read_bytes()
            zout.writestr(info.filename, data)
    return dst


@pytest.mark.parametrize("binary", ["built", "pythonfmu"])
def test_vehicle_fmu_runs_when_the_host_already_imported_another_pythonfmu(built_fmus, foreign, tmp_path, binary):
    fmu = built_fmus / "vehicle.fmu"
    if binary == "pythonfmu":
        fmu = _swap_binary(fmu, tmp_path / "vehicle_pythonfmu_binary.fmu", _pythonfmu_binary())
    res = _run_child(_FOREIGN_CHILD, {"foreign": str(foreign), "fmu": str(fmu)})
    assert res["error"] is None, res
    assert res["worst"] <= 1e-12


@pytest.mark.parametrize("binary", ["built", "pythonfmu"])
def test_private_pythonfmu_copy_is_immune_to_the_hosts_pythonfmu(built_fmus, foreign, tmp_path, binary):
    """With the bundled copy renamed, the FMU runs right next to a different pythonfmu,
    with the binary the build ships and with pythonfmu 0.7.0's own prebuilt binary."""
    fmu = tmp_path / "vehicle_private.fmu"
    pkg = privatize_pythonfmu(built_fmus / "vehicle.fmu", fmu,
                              binary=_pythonfmu_binary() if binary == "pythonfmu" else None)
    with zipfile.ZipFile(fmu) as z:
        names = z.namelist()
    assert not any(n.startswith("resources/pythonfmu/") for n in names)
    assert f"resources/{pkg}/_pythonfmu/fmi2slave.py" in names
    assert any(n.startswith("binaries/linux64/") for n in names)
    # A fresh staging cache: the already staged package of this name has no _pythonfmu.
    env = dict(os.environ, METRO_COSIM_CACHE=str(tmp_path / "cache"))
    res = _run_child(_FOREIGN_CHILD, {"foreign": str(foreign), "fmu": str(fmu)}, env=env)
    assert res["host_pythonfmu"] == "0.6.9+foreign-test"
    assert res["error"] is None, res
    assert res["fmi2slave_module"] == f"{pkg}._pythonfmu.fmi2slave"
    assert res["worst"] <= 1e-12
    assert res["pythonfmu_modules_from_fmu"] == []


# ---------------------------------------------------------------------------------------
# Where each FMU's package is imported from when several FMUs share the process.
_STAGING_CHILD = r'''
import json, sys
from fmpy import read_model_description, extract
from fmpy.fmi2 import FMU2Slave
res = {}
for path in json.loads(sys.argv[1])["fmus"]:
    md = read_model_description(path)
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="x")
    s.instantiate()
for name, mod in sys.modules.items():
    if name.startswith("metro_") and name.endswith(".kernels"):
        res[name.split("_")[1]] = mod.__file__
print("RESULT " + json.dumps(res))
'''


def test_every_fmu_imports_its_package_from_the_stable_cache(built_fmus):
    from fmus.common.cache import cache_dir

    res = _run_child(_STAGING_CHILD, {"fmus": [str(built_fmus / "track.fmu"), str(built_fmus / "vehicle.fmu")]})
    cache = str(cache_dir() / "fmu-packages")
    assert set(res) == {"track", "vehicle"}
    for name, file in res.items():
        assert file.startswith(cache), (name, file)
