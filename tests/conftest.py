"""Shared fixtures: FMUs built once per test session, FMU modules forgotten per module.

The helpers behind them, and those the tests share, are in tests/support/ (``builds``:
FMU builds; ``fmi``: FMPy slaves and loggers; ``numeric``: RMS and test data; ``mock``:
the master's mock instance). ``default_run_7s``: the paper's 7 s run, once per session for the
tests that need it whole.

In parallel (pytest-xdist, ``-n 2 --dist loadgroup``: the README's test command), the
tests of one file run in one worker (the file's module fixtures are computed once), those
using ``default_run_7s`` in one worker (:data:`COSTLY_SESSION_FIXTURES`); files are handed
out costliest first (:data:`COST_S`), and the FMUs are built once for all workers, in a
child process started before them (tests.support.builds.start_shared_build).
"""
from __future__ import annotations

import os
import signal

import pytest

from tests.support.builds import built_fmus as _built_once, forget_fmu_modules, start_shared_build

#: session fixtures that cost a lot (s, one core): in parallel, the tests using one of them
#: form one xdist group, so that it is computed once (else in every worker that runs one)
COSTLY_SESSION_FIXTURES = ("default_run_7s",)

#: about what each costly group of tests takes (s of wall time; a group is a test file, or a
#: fixture of COSTLY_SESSION_FIXTURES; measured in the whole suite on 2 workers, load 5-6):
#: workers take the costliest first, so that none is left with a long one at the end; the
#: groups that need no FMU come first (they run while the FMUs build). Groups not named here
#: follow in collection order. A wrong value costs balance, never a test.
COST_S = {
    "default_run_7s": 170, "tests/master/test_study.py": 239, "tests/interop/test_third_party.py": 194,
    "tests/master/test_workers.py": 99, "tests/fmus/test_compliance.py": 98, "tests/interop/test_c_host.py": 83,
    "tests/master/test_archives.py": 83, "tests/master/test_interrupts.py": 73,
    "tests/fmus/test_native_wrapper.py": 69, "tests/master/test_report_statistics.py": 69,
    "tests/fmus/test_vehicle_track_fmu.py": 68, "tests/interop/test_windows.py": 68,
    "tests/master/test_master.py": 64, "tests/fmus/test_isolation.py": 61,
    "tests/master/test_scenarios_coupled.py": 55, "tests/fmus/test_fmu_state.py": 52,
    "tests/master/test_resume.py": 87, "tests/fmus/test_drive_fmu.py": 34, "tests/fmus/test_start_values.py": 28,
    "tests/master/test_recording_speed.py": 23, "tests/master/test_full_disk.py": 18,
    "tests/master/test_master_track.py": 17, "tests/fmus/test_vehicle_fmu.py": 17,
    "tests/interop/test_container.py": 16,
    # no FMU
    "tests/models/test_track_periodic.py": 56, "tests/models/test_track_moving.py": 28,
    "tests/models/test_wheel_defects.py": 12,
}

#: the groups the two workers start with: one compiles the track's kernels, the other the
#: vehicle's (a fresh clone has no numba cache: both compiling the same kernels at once would
#: do the work twice; later groups load what the first ones cached)
FIRST = ("tests/models/test_track_periodic.py", "tests/models/test_vehicle_model.py")


def _is_worker(config) -> bool:
    return hasattr(config, "workerinput")


def _distributes(config) -> bool:
    """This process is pytest-xdist's controller, handing tests out to workers."""
    return config.pluginmanager.has_plugin("dsession")


def pytest_configure(config):
    if _distributes(config) and config.getvalue("dist") == "loadgroup":
        config.option.loadscopereorder = False      # the order of COST_S, not the number of tests


def pytest_sessionstart(session):
    """The controller starts the FMU build for its workers (none of them builds it again)."""
    config = session.config
    if _distributes(config) and not os.environ.get("METRO_COSIM_TEST_FMUS"):
        config._metro_fmu_build = start_shared_build(config._tmp_path_factory.getbasetemp())


def pytest_sessionfinish(session):
    proc = getattr(session.config, "_metro_fmu_build", None)
    if proc is not None and proc.poll() is None:      # the run ended before any test needed them
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait()


def _group(item) -> str:
    for name in COSTLY_SESSION_FIXTURES:
        if name in item.fixturenames:
            return name
    return item.nodeid.split("::", 1)[0]


def pytest_collection_modifyitems(config, items):
    """In xdist's workers with ``--dist loadgroup``: each test in its file's group (or the
    group of the costly session fixture it uses), the groups that need no FMU first (FIRST
    the very first), then the costliest first (every worker collects the same order)."""
    if not (_is_worker(config) and config.getvalue("loadgroup")):       # set by xdist in its workers
        return
    needs_fmus = set()
    for item in items:
        group = _group(item)
        if "built_fmus" in item.fixturenames:
            needs_fmus.add(group)
        if item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(group))
    def order(item):
        group = _group(item)
        return (group in needs_fmus, FIRST.index(group) if group in FIRST else len(FIRST), -COST_S.get(group, 0.0))

    items.sort(key=order)       # stable: the tests of a group keep their order


@pytest.fixture(scope="session")
def built_fmus(request, tmp_path_factory):
    """Folder with every FMU `metro-cosim build` makes (built once per session; in xdist's
    workers, once for all of them, in the folder their base temporary folders share)."""
    shared = tmp_path_factory.getbasetemp().parent if _is_worker(request.config) else None
    return _built_once(shared)


@pytest.fixture(scope="module")
def fmu_dir(built_fmus):
    """The same folder, under the name the master's tests use."""
    return built_fmus


@pytest.fixture(scope="session")
def default_run_7s(built_fmus, tmp_path_factory):
    """The paper's 7 s traction run (the default system on the session's FMUs, report
    included; a :class:`~orchestrator.master.RunResult`), run once for the tests that need
    the whole run: tests/master/test_master_long.py (the paper's findings) and
    tests/master/test_resume.py (the uninterrupted run a killed and resumed one must
    equal byte for byte). Read-only: a test that changes its folder spoils the others."""
    from orchestrator.master import run_system
    from orchestrator.system import default_system

    return run_system(default_system(built_fmus), tmp_path_factory.mktemp("run7"), stop_time=7.0,
                      progress=False, report=True)


@pytest.fixture(scope="module", autouse=True)
def _forget_fmu_modules():
    """Leave no FMU module behind for later builds in this process
    (tests.support.builds.forget_fmu_modules)."""
    yield
    forget_fmu_modules()
