"""Feasibility of a sampled trajectory against vehicle limits: thrust, tilt, speed."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mission.traj.config import VehicleLimits
from mission.types import Trajectory


@dataclass(frozen=True, slots=True)
class Finding:
    """One limit violation: the worst sample of one kind.

    Attributes
    ----------
    kind : ``"max_thrust"``, ``"min_thrust"``, ``"tilt"`` or ``"speed"``.
    value : worst value (N, deg or m/s).
    limit : the limit it violates (same unit).
    time_s : when the worst value occurs.
    fraction : fraction of samples that violate the limit.
    """

    kind: str
    value: float
    limit: float
    time_s: float
    fraction: float

    @property
    def message(self) -> str:
        """One line for people."""
        units = {"max_thrust": "N", "min_thrust": "N", "tilt": "deg", "speed": "m/s"}[self.kind]
        return (
            f"{self.kind} {self.value:.3g} {units} beyond limit {self.limit:.3g} {units} "
            f"at t = {self.time_s:.2f} s ({100 * self.fraction:.1f}% of samples)"
        )


def tilt_deg(trajectory: Trajectory) -> np.ndarray:
    """Angle between the thrust direction and straight up (-e3 in NED), per sample."""
    up = -trajectory.thrust_direction_ned[:, 2]
    return np.degrees(np.arccos(np.clip(up, -1.0, 1.0)))


def check(trajectory: Trajectory, limits: VehicleLimits) -> list[Finding]:
    """Compare thrust (eq. 22), tilt and speed with ``limits``; return the violations."""
    t = trajectory.t_s
    max_f = limits.max_thrust_newton
    if max_f is None:
        max_f = limits.thrust_to_weight * trajectory.mass_kg * trajectory.gravity_m_s2
    speed = np.linalg.norm(trajectory.velocity_ned_m_s, axis=1)
    checks = (
        ("max_thrust", trajectory.thrust_newton, float(max_f), 1.0),
        ("min_thrust", trajectory.thrust_newton, float(limits.min_thrust_newton), -1.0),
        ("tilt", tilt_deg(trajectory), float(limits.max_tilt_deg), 1.0),
        ("speed", speed, float(limits.max_speed_m_s), 1.0),
    )
    findings: list[Finding] = []
    for kind, values, limit, sign in checks:
        excess = sign * (values - limit)
        bad = excess > 1e-9 * max(1.0, abs(limit))
        if np.any(bad):
            i = int(np.argmax(excess))
            findings.append(
                Finding(kind, float(values[i]), limit, float(t[i]), float(np.mean(bad)))
            )
    return findings
