"""AscTec Hummingbird as parameterised by RotorPy (a light, agile third preset).

Source: spencerfolk/rotorpy ``rotorpy/vehicles/hummingbird_params.py`` (mass 0.5 kg, inertia,
arm 0.17 m X, k_eta 5.57e-06, k_m/k_eta = 0.0244, k_d 1.19e-04, rotor limit 1500 rad/s,
motor time constant 0.005 s).
"""

from __future__ import annotations

import math

from sim.airframes.params import AirframeParams

_K_ETA = 5.57e-06
_W_MAX = 1500.0
_XY = 0.17 / math.sqrt(2.0)

HUMMINGBIRD = AirframeParams(
    name="hummingbird",
    mass_kg=0.5,
    inertia_kg_m2=((3.65e-3, 0.0, 0.0), (0.0, 3.68e-3, 0.0), (0.0, 0.0, 7.03e-3)),
    rotor_positions_frd_m=((_XY, _XY), (-_XY, -_XY), (_XY, -_XY), (-_XY, _XY)),
    rotor_directions=(1, 1, -1, -1),
    yaw_moment_coefficient_m=0.0244,
    rotor_thrust_max_newton=_K_ETA * _W_MAX**2,
    motor_time_constant_up_s=0.005,
    motor_time_constant_down_s=0.005,
    thrust_coefficient_n_s2=_K_ETA,
    # RotorPy k_d = 1.19e-4 N/(rad/s)/(m/s) per rotor at the hover rotor speed, four rotors.
    rotor_drag_coefficient_n_s_m=4.0 * 1.19e-4 * (0.5 * 9.81 / 4.0 / _K_ETA) ** 0.5,
    # RotorPy's quadratic parasitic drag c_D = 0.5e-2 N/(m/s)^2, linearised at 5 m/s.
    body_drag_coefficient_n_s_m=0.025,
    source="RotorPy vehicles/hummingbird_params.py (drag linearised)",
)
