"""Parameters that more than one FMU needs, declared once (one source of truth).

The vehicle and the traction FMU both need the gear ratio and the wheel radius (the
traction characteristic is a tractive effort at the rims, turned into a motor torque);
each FMU declares these very objects among its own parameters, so a default changes in
one place. A system must give both FMUs the same values (the default system does).
"""
from __future__ import annotations

from .parameters import Parameter, positive

PINION_TEETH = Parameter("gear.pinion_teeth", 20, "1",
                         "Number of teeth of the pinion (gear ratio z_g/z_p)", "Z_g (pinion)",
                         "paper Table 1", min=3, max=1000, kind="integer")
GEAR_TEETH = Parameter("gear.gear_teeth", 107, "1",
                       "Number of teeth of the gear wheel (gear ratio z_g/z_p)", "Z_g (gear)",
                       "paper Table 1", min=3, max=1000, kind="integer")
WHEEL_RADIUS = positive("wheel.radius", 0.42, "m", "Wheel rolling radius", "R_0", "paper Table 2")
