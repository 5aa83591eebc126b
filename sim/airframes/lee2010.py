"""The paper group's vehicle (m = 4.34 kg): Lee, Leok & McClamroch, CDC 2010.

Source: T. Lee, M. Leok, N. H. McClamroch, "Geometric tracking control of a quadrotor UAV on
SE(3)", CDC 2010 (m = 4.34 kg, J = diag(0.0820, 0.0845, 0.1377) kg m^2, d = 0.315 m,
c_tau_f = 8.004e-4 m), the values the Sanyal group's ``Main_Trajectory_Control.m`` uses.
Lee gives no rotor limit: ``rotor_thrust_max_newton`` assumes thrust-to-weight 2. No motor lag
(the paper's model has none). '+' configuration, rotor 1 at the front, rotors 1 and 3 clockwise.
"""

from __future__ import annotations

from sim.airframes.params import AirframeParams

_D = 0.315  # arm length [m]

LEE2010 = AirframeParams(
    name="lee2010",
    mass_kg=4.34,
    inertia_kg_m2=((0.0820, 0.0, 0.0), (0.0, 0.0845, 0.0), (0.0, 0.0, 0.1377)),
    rotor_positions_frd_m=((_D, 0.0), (0.0, _D), (-_D, 0.0), (0.0, -_D)),
    rotor_directions=(-1, 1, -1, 1),
    yaw_moment_coefficient_m=8.004e-4,
    rotor_thrust_max_newton=2.0 * 4.34 * 9.81 / 4.0,  # assumed T/W = 2 (Lee gives none)
    source="Lee, Leok & McClamroch, CDC 2010; T/W = 2 assumed",
)
