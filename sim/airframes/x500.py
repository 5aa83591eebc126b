"""PX4's Holybro X500 as simulated by PX4 gz SITL (the default airframe).

Source: PX4/PX4-gazebo-models ``models/x500_base/model.sdf`` (mass, inertia, rotor poses) and
``models/x500/model.sdf`` (motor plugins: motorConstant 8.54858e-06, maxRotVelocity 1000,
momentConstant 0.016, timeConstantUp 0.0125, timeConstantDown 0.025, rotorDragCoefficient
8.06428e-05). Rotor order and spin follow PX4's quad-x: 1 front-right CCW, 2 rear-left CCW,
3 front-left CW, 4 rear-right CW.
"""

from __future__ import annotations

from sim.airframes.params import AirframeParams

_K_F = 8.54858e-06  # motorConstant [N/(rad/s)^2]
_W_MAX = 1000.0  # maxRotVelocity [rad/s]
_ARM = 0.174  # |x| = |y| of each rotor hub [m]
# rotorDragCoefficient [N/(m/s)/(rad/s)] times the hover rotor speed, times four rotors.
_W_HOVER = (2.0 * 9.81 / 4.0 / _K_F) ** 0.5

X500 = AirframeParams(
    name="x500",
    mass_kg=2.0,
    inertia_kg_m2=(
        (0.02166666666666667, 0.0, 0.0),
        (0.0, 0.02166666666666667, 0.0),
        (0.0, 0.0, 0.04),
    ),
    rotor_positions_frd_m=((_ARM, _ARM), (-_ARM, -_ARM), (_ARM, -_ARM), (-_ARM, _ARM)),
    rotor_directions=(1, 1, -1, -1),
    yaw_moment_coefficient_m=0.016,
    rotor_thrust_max_newton=_K_F * _W_MAX**2,
    motor_time_constant_up_s=0.0125,
    motor_time_constant_down_s=0.025,
    thrust_coefficient_n_s2=_K_F,
    rotor_drag_coefficient_n_s_m=4.0 * 8.06428e-05 * _W_HOVER,
    body_drag_coefficient_n_s_m=0.1,
    source="PX4-gazebo-models x500_base/model.sdf + x500/model.sdf (PX4 gz SITL)",
)
