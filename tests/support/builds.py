"""FMUs for the tests: the project's FMUs built once per process, a deliberately failing
traction FMU, and forgetting the modules FMUs leave in the test process.

``built_fmus()`` builds vehicle, track and traction FMUs into one temporary folder the
first time it is called in a process and returns that folder afterwards (or the folder in
``METRO_COSIM_TEST_FMUS`` when set, built there if missing). The session fixture
``built_fmus`` (tests/conftest.py) is this folder. Where several processes share one folder
(pytest-xdist's workers: ``built_fmus(shared=...)``; ``METRO_COSIM_TEST_FMUS``), the build
is made under a lock (:func:`build_lock`) and marked complete, so it is made once and no
process reads a half-built folder: :func:`start_shared_build` starts it in a child process
holding that lock before the workers start, a worker waits for the lock and builds itself
only where that build did not complete (its error is then the test's).

``build_failing_traction_fmu(path, fail_at)`` builds a small pythonfmu FMU that offers the
traction interface (inputs ``motorI.rotor_speed``, ``command``; outputs ``motorI.torque``)
and raises an exception in its ``do_step`` once the time reaches ``fail_at``: the test case
of an FMU failing mid-run.
"""
from __future__ import annotations

import atexit
import contextlib
import fcntl
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import uuid
from pathlib import Path

from fmus.common.interface import COMMAND, MOTOR_TORQUE, N_MOTORS, ROTOR_SPEED

__all__ = ["built_fmus", "build_lock", "start_shared_build", "fmi_binaries_of", "forget_fmu_modules", "build_failing_traction_fmu", "FAILURE_MESSAGE",
           "TRACTION_INTERFACE_VARIABLES"]

_BUILT: Path | None = None

FAILURE_MESSAGE = "inverter overtemperature (injected test fault)"


def built_fmus(shared: Path | None = None) -> Path:
    """The folder with vehicle.fmu, track.fmu and traction.fmu, built once per process.

    ``shared``: a folder the processes of one test run share (pytest-xdist's workers); the
    FMUs are then in ``shared/fmus``, built there once for all of them (:func:`_build_once`)."""
    global _BUILT
    if _BUILT is not None:
        return _BUILT
    env = os.environ.get("METRO_COSIM_TEST_FMUS")
    if env:
        d = Path(env)
        with build_lock(d):
            if not all((d / f"{n}.fmu").is_file() for n in ("vehicle", "track", "traction")):
                from orchestrator.build import build_all

                build_all(d)
    elif shared is not None:
        d = Path(shared) / "fmus"
        _build_once(d)
    else:
        from orchestrator.build import build_all

        d = Path(tempfile.mkdtemp(prefix="metro_test_fmus_"))
        atexit.register(shutil.rmtree, d, True)
        build_all(d)
    _BUILT = d
    return d


_COMPLETE = ".complete"


@contextlib.contextmanager
def build_lock(folder: Path):
    """An exclusive lock (``flock``) on ``<folder>.lock``, held for the ``with`` block;
    yields the lock file's descriptor."""
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(folder.with_name(folder.name + ".lock"), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield fd
    finally:
        os.close(fd)


def _build_once(folder: Path) -> None:
    """Build every FMU into ``folder`` unless a complete build is there, under the folder's
    lock: processes sharing the folder wait for the one building (a folder another build
    left incomplete is built anew)."""
    folder = Path(folder)
    with build_lock(folder):
        if (folder / _COMPLETE).is_file():
            return
        from orchestrator.build import build_all

        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir(parents=True)
        build_all(folder)
        (folder / _COMPLETE).write_text("ok")


_SHARED_BUILD = """
import sys
from pathlib import Path
from tests.support.builds import _COMPLETE
folder = Path(sys.argv[1])
if not (folder / _COMPLETE).is_file():
    import shutil
    from orchestrator.build import build_all
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    build_all(folder)
    (folder / _COMPLETE).write_text("ok")
"""


def start_shared_build(shared: Path) -> subprocess.Popen:
    """Start building the FMUs into ``shared/fmus`` in a child process (its own session,
    output in ``shared/fmus.log``) that holds the folder's lock from before this returns
    until it ends: workers started afterwards find the FMUs complete or wait for them."""
    folder = Path(shared) / "fmus"
    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ)
    env["PYTHONPATH"] = str(root) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    with build_lock(folder) as fd, open(folder.with_name("fmus.log"), "wb") as log:
        return subprocess.Popen([sys.executable, "-c", _SHARED_BUILD, str(folder)], cwd=root, env=env,
                                stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                pass_fds=(fd,), start_new_session=True)


def fmi_binaries_of(fmus, folder: Path) -> Path:
    """``folder`` with the FMI binaries (``binaries/linux64/*.so``, ``binaries/win64/*.dll``)
    of the built ``fmus``, named by model identifier: the ``wrappers`` folder of
    orchestrator.build's ``build_fmu`` / ``build_all``, so that a test's own build takes the
    session build's binaries (they depend on the model identifier only) instead of
    compiling them again (the win64 one with MinGW-w64: ~15 s)."""
    import zipfile

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for fmu in fmus:
        with zipfile.ZipFile(fmu) as z:
            for m in z.namelist():
                if m.startswith(("binaries/linux64/", "binaries/win64/")) and m.endswith((".so", ".dll")):
                    (folder / m.rsplit("/", 1)[1]).write_bytes(z.read(m))
    return folder


#: modules our FMUs bring into the host process: the model packages and slave scripts
#: (``metro_<name>_<version>_<hash>[_slave]``) and the test FMUs' scripts
#: (``failing_traction_<hash>``)
_FMU_MODULE = re.compile(r"^(metro_[a-z]+_\d+_\d+_\d+_[0-9a-f]{10}(_slave)?|failing_traction_[0-9a-f]{10})(\.|$)")


def forget_fmu_modules() -> list[str]:
    """Drop the FMUs' modules from ``sys.modules`` (test hygiene, once every instance is
    freed): a later build of the same FMU in this process (orchestrator.build) would
    otherwise import the FMU's cached copy, whose classes derive from the FMU's private
    pythonfmu, and pythonfmu's builder would find no Fmi2Slave class."""
    gone = [m for m in sys.modules if _FMU_MODULE.match(m)]
    for m in gone:
        del sys.modules[m]
    return gone


def _traction_interface_variables() -> str:
    """The traction interface (fmus/common/interface.py) as pythonfmu registrations, for
    the body of an ``__init__``: rotor speeds and command in, torques out (100 N m each)."""
    return f'''        self.command = {COMMAND.start!r}
        for i in range(1, {N_MOTORS + 1}):
            setattr(self, "w%d" % i, 0.0)
            setattr(self, "t%d" % i, 100.0)
            self.register_variable(Real({json.dumps(ROTOR_SPEED.pattern.replace("{}", "%d"))} % i, causality=Fmi2Causality.input,
                                        getter=(lambda i=i: getattr(self, "w%d" % i)),
                                        setter=(lambda v, i=i: setattr(self, "w%d" % i, v))))
        self.register_variable(Real({json.dumps(COMMAND.name())}, causality=Fmi2Causality.input,
                                    getter=lambda: self.command, setter=lambda v: setattr(self, "command", v)))
        for i in range(1, {N_MOTORS + 1}):
            self.register_variable(Real({json.dumps(MOTOR_TORQUE.pattern.replace("{}", "%d"))} % i, causality=Fmi2Causality.output,
                                        getter=(lambda i=i: getattr(self, "t%d" % i))))
'''


#: the traction interface of the test FMUs, for the body of an ``__init__``
#: (``{interface}`` in a slave template): inputs motorI.rotor_speed and command, outputs
#: motorI.torque = 100 N m
TRACTION_INTERFACE_VARIABLES = _traction_interface_variables()

_FAILING_TEMPLATE = '''"""A traction FMU that fails on purpose (metro-cosim tests)."""
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class {cls}(Fmi2Slave):
    description = "Traction interface that raises in doStep at t >= fail_at (test)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.fail_at = {fail_at!r}
{interface}
    def do_step(self, current_time, step_size):
        if current_time + step_size >= self.fail_at - 1e-12:
            raise RuntimeError("{message}")
        return True
'''


def build_failing_traction_fmu(path: str | Path, fail_at: float = 0.02) -> Path:
    """Build the failing traction FMU at ``path`` (unique module name per build)."""
    from pythonfmu.builder import FmuBuilder

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cls = f"failing_traction_{uuid.uuid4().hex[:10]}"
    with tempfile.TemporaryDirectory(prefix="metro_failing_") as tmp:
        script = Path(tmp) / f"{cls}.py"
        script.write_text(_FAILING_TEMPLATE.format(cls=cls, fail_at=float(fail_at), message=FAILURE_MESSAGE,
                                                   interface=TRACTION_INTERFACE_VARIABLES))
        built = FmuBuilder.build_FMU(script, dest=tmp)
        shutil.move(str(built), path)
    return path
