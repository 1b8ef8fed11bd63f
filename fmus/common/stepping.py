"""What counts as a change of the communication step (shared by the models' integrators).

The two-step integrators (Zhai's method) restart, with one step of psi = phi = 0, when
the step size changes. Repeated restarts are unstable, so a step that differs from the
last one only by rounding must not restart them: a last-bit difference, or the rounding
of a master's communication points. A master that keeps time in integers (libcosim: whole
nanoseconds) passes dt = t(n+1) - t(n) computed in doubles, off by up to ulp(t): at 1e-4 s
those steps are 1.1e-12 apart from t = 0.5 s on (docs/interoperability.md).
"""
from __future__ import annotations

import sys

#: rounding of a master's time points, relative to the time (8 x the double epsilon)
TIME_ROUNDING = 8.0 * sys.float_info.epsilon


def is_step_change(h: float, h_last: float, dt: float, time: float, n: int) -> bool:
    """Whether the internal step ``h`` = ``dt`` / ``n`` [s] differs from the last one,
    ``h_last``, by more than rounding at model time ``time`` [s]."""
    return abs(h - h_last) > (1e-12 * dt + TIME_ROUNDING * (abs(time) + dt)) / n
