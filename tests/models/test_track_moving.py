"""Time stepping: moving load (check 2), preserved equilibrium, stability of the explicit
integration, and the harmonic response against the frequency-domain receptance."""
from __future__ import annotations

import math

import numpy as np
import pytest

from fmus.common.blas import single_blas_thread
from fmus.track.model import TrackModel

X0 = np.array([40.0, 37.8, 24.1, 21.9])
P = 70e3


@pytest.fixture(scope="module")
def model():
    """The beam alone: no frequency split (the split has its own test below)."""
    return TrackModel({"irregularity.kind": 0, "wheel_rail.split_frequency": 0.0})


@pytest.fixture(scope="module")
def split_model():
    return TrackModel({"irregularity.kind": 0})


def test_moving_load_quasi_static(model):
    """70 kN on wheel 1 moving at 10 m/s: deflection under it = the static one at each
    position, within 5 % (the track's lowest resonance ~250 Hz >> 10 m/s / 0.6 m)."""
    loads = np.array([P, 0, 0, 0])
    model.initialize(X0, loads)
    dt, v = 2e-4, 10.0
    x = X0.copy()
    errs = []
    with single_blas_thread():      # the one BLAS thread static_deflection takes, set once, not 2500 times
        for i in range(round(0.6 / dt)):
            x = x + v * dt
            model.step(dt, x, loads)
            if model.time > 0.1:
                zs = model.static_deflection([x[0]], [P], [x[0]])[0]
                errs.append(model.rail_z[0] / zs - 1.0)
    errs = np.array(errs)
    print(f"moving 10 m/s: max |z/z_static - 1| = {100 * np.max(np.abs(errs)):.3f} %, "
          f"mean {100 * errs.mean():+.3f} %")
    assert np.max(np.abs(errs)) < 0.05
    assert model.time == pytest.approx(0.6)


def test_zero_force_stays_zero(model):
    model.initialize(X0)
    for _ in range(200):
        model.step(2e-4, X0, np.zeros(4))
    assert np.all(model.rail_z == 0.0) and np.all(model.state == 0.0)


def test_preloaded_equilibrium_preserved(model):
    """Preloaded with the static loads, stepping with the same loads at rest stays put:
    the dynamic force (contact force minus preload) is zero."""
    loads = np.array([P, P * 1.01, P * 0.99, P])
    model.initialize(X0, loads)
    z0 = model.rail_z.copy()
    for dt in (2e-4, 1e-4, 3.3e-5, 5e-4):  # step changes restart the two-step method
        for _ in range(100):
            model.step(dt, X0, loads)
    assert np.max(np.abs(model.rail_z / z0 - 1.0)) < 1e-9
    assert np.max(np.abs(model.rail_vz)) < 1e-9


def _free_vibration_energy_ratio(model, factor, steps=10000):
    """Energy after ``steps`` internal steps of ``factor`` x the stability limit, from a
    random state (every mode excited), over the initial energy."""
    rng = np.random.default_rng(0)
    model.initialize(X0)
    model.state[0] = rng.normal(size=model.n_dof) * 1e-6
    model.state[1] = rng.normal(size=model.n_dof) * 1e-6 * model.omega_max
    model.state[2] = -model.K @ model.state[0] - model.C @ model.state[1]
    model.state[3] = model.state[2]

    def energy():
        u, v = model.state[0], model.state[1]
        return 0.5 * (v @ v + u @ model.K @ u)

    e0 = energy()
    saved = model.internal_step
    model.internal_step = h = factor * model.stability_limit
    try:
        with np.errstate(all="ignore"):
            for _ in range(steps // 200):
                model.step(200 * h, X0, np.zeros(4))
    finally:
        model.internal_step = saved
    e = energy()
    return e / e0 if np.isfinite(e) else np.inf


def test_free_vibration_is_stable(model):
    """At the default step (0.8 x limit) and at 0.95 x the computed limit every mode
    decays; at 1.05 x it blows up: the computed limit is the real one."""
    assert _free_vibration_energy_ratio(model, 0.8) < 1e-6
    assert _free_vibration_energy_ratio(model, 0.95) < 1e-6
    assert _free_vibration_energy_ratio(model, 1.05) > 1e6


def harmonic_amplitude(model, freq, f0=1e4):
    """Force F0 sin(w t) at wheel 1, held per step (dt = period/40) as its exact step mean:
    the steady amplitude of the rail under it [m/N], and dt."""
    model.initialize(X0)
    w = 2 * math.pi * freq
    dt = 1.0 / freq / 40
    t, zs, ts = 0.0, [], []
    for i in range(int(0.12 * freq) * 40):
        mean = f0 * (math.cos(w * t) - math.cos(w * (t + dt))) / (w * dt)
        model.step(dt, X0, np.array([mean, 0, 0, 0]))
        t += dt
        if t > 0.06:  # transient decays in a few ms (heavily damped track)
            zs.append(model.rail_z[0])
            ts.append(t)
    ts, zs = np.array(ts), np.array(zs)
    a = np.column_stack([np.sin(w * ts), np.cos(w * ts)])
    coef = np.linalg.lstsq(a, zs, rcond=None)[0]
    return math.hypot(*coef) / f0, dt


@pytest.mark.parametrize("freq", [100.0, 900.0])
def test_harmonic_response_matches_receptance(model, freq):
    """The beam's steady amplitude equals |H(f)| within 3 % (time integration accuracy of
    Zhai's method at the default step; 900 Hz ~ the mesh frequency at 80 km/h)."""
    amp, _ = harmonic_amplitude(model, freq)
    h = abs(model.point_receptance(X0[0], [freq])[0])
    print(f"{freq:.0f} Hz: time-domain {amp:.4e} m/N, receptance {h:.4e} m/N, "
          f"diff {100 * (amp / h - 1):+.2f} %")
    assert amp == pytest.approx(h, rel=0.03)


@pytest.mark.parametrize("freq", [100.0, 250.0, 900.0])
def test_split_response_is_beam_below_and_local_model_above(split_model, freq):
    """With the frequency split the rail under the wheel answers H_beam G + H_local (1 - G):
    G the two discrete first-order low passes at wheel_rail.split_frequency (per exchange),
    H_local = 1/(k - m w^2 + i w c) the local model the track sends. Amplitude within 3 %."""
    m = split_model
    amp, dt = harmonic_amplitude(m, freq)
    w = 2 * math.pi * freq
    alpha = 1.0 - math.exp(-2 * math.pi * m.parameters["wheel_rail.split_frequency"] * dt)
    z = np.exp(1j * w * dt)
    g = (alpha / (1.0 - (1.0 - alpha) / z)) ** 2
    mass, k, c = (v[0] for v in m.local_model([X0[0]]))
    h_local = 1.0 / (k - mass * w * w + 1j * w * c)
    h_beam = m.point_receptance(X0[0], [freq])[0]
    expected = abs(h_beam * g + h_local * (1.0 - g))
    print(f"{freq:.0f} Hz: split {amp:.4e} m/N, expected {expected:.4e} m/N, beam "
          f"{abs(h_beam):.4e}, local model {abs(h_local):.4e}")
    assert amp == pytest.approx(expected, rel=0.03)


def test_internal_step_from_stiffest_mode(model):
    s = model.summary()
    assert s["stiffest_mode_Hz"] == pytest.approx(2572.6, rel=1e-3)
    # Zhai (psi = phi = 1/2): omega h < 2 undamped, a little less with damping
    assert 1.7 < model.stability_limit * 2 * math.pi * s["limiting_mode_Hz"] < 2.0
    assert model.internal_step == pytest.approx(0.8 * model.stability_limit)


def test_rail_velocity_is_the_rate_along_the_wheel_path(model):
    """rail_vz = d/dt z_r(x_w(t), t) (partial time derivative + speed x slope): it matches the
    central difference of rail_z under a moving, pulsating load."""
    model.initialize(X0, np.array([P, 0, 0, 0]))
    dt, v = 1e-4, 20.0
    x = X0.copy()
    zs, vs = [], []
    for i in range(1500):
        x = x + v * dt
        t = (i + 0.5) * dt
        model.step(dt, x, np.array([P + 2e4 * math.sin(2 * math.pi * 60 * t), 0, 0, 0]))
        zs.append(model.rail_z[0])
        vs.append(model.rail_vz[0])
    zs, vs = np.array(zs[500:]), np.array(vs[500:])
    dzdt = (zs[2:] - zs[:-2]) / (2 * dt)
    err = np.sqrt(np.mean((vs[1:-1] - dzdt) ** 2)) / np.sqrt(np.mean(dzdt ** 2))
    print(f"rail_vz vs d(rail_z)/dt: relative RMS difference {100 * err:.2f} %")
    assert err < 0.02


def test_get_set_state_replays_bit_identically(model):
    model.initialize(X0, np.full(4, P))
    x = X0.copy()
    for _ in range(10):
        x = x + 1e-3
        model.step(1e-4, x, np.full(4, P * 1.1))
    saved = model.get_state()

    def run():
        xx = x.copy()
        for i in range(20):
            xx = xx + 1e-3
            model.step(1e-4, xx, np.full(4, P * (1 + 0.01 * i)))
        return np.concatenate([model.rail_z, model.rail_vz, model.rail_mass, [model.time]])

    first = run()
    model.set_state(saved)
    assert run().tobytes() == first.tobytes()
