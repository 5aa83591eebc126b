"""A simple LiPo battery drained by rotor thrust (momentum theory), for BATTERY_STATUS.

Electrical power is the ideal induced power of the rotors divided by a figure of merit, plus a
constant avionics load: P = T^1.5 / sqrt(2 rho A) / FM + P_avionics (momentum theory, Leishman,
*Principles of Helicopter Aerodynamics*, eq. 2.15, hover). For the x500 (A ≈ 0.2 m² of disc,
T ≈ 20 N in hover, FM = 0.5) this gives ≈ 250 W, ≈ 17 A at 14.8 V, about 17 minutes on 5 Ah:
the order of magnitude of a real x500. Voltage is a linear open-circuit curve between the
empty and charged cell voltages minus an internal-resistance drop. Capacity and cell count come
from the PX4 parameters BAT1_CAPACITY and BAT1_N_CELLS.

A pack that has delivered its capacity is **depleted**: it can no longer power the motors (the
flight core then stops them, and a vehicle in the air falls). PX4 SITL never gets there (its
simulated battery stops draining at SIM_BAT_MIN_PCT); this vehicle does, so its battery failsafe
(``sim.commander``, COM_LOW_BAT_ACT) matters as it does on a real vehicle.

Warning levels follow PX4's ``Battery::determineWarning``: the state of charge *below*
BAT_EMERGEN_THR is EMERGENCY, below BAT_CRIT_THR CRITICAL, below BAT_LOW_THR LOW.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

AIR_DENSITY_KG_M3 = 1.225


class BatteryWarning(enum.IntEnum):
    """PX4 ``battery_status.warning`` levels (``WARNING_NONE`` .. ``WARNING_EMERGENCY``)."""

    NONE = 0
    LOW = 1
    CRITICAL = 2
    EMERGENCY = 3


def battery_warning(
    remaining: float, low_thr: float, crit_thr: float, emergen_thr: float
) -> BatteryWarning:
    """The warning level of a state of charge ``remaining`` in [0, 1] (PX4: strict ``<``)."""
    if remaining < emergen_thr:
        return BatteryWarning.EMERGENCY
    if remaining < crit_thr:
        return BatteryWarning.CRITICAL
    if remaining < low_thr:
        return BatteryWarning.LOW
    return BatteryWarning.NONE


@dataclass(frozen=True, slots=True)
class BatteryReading:
    """What BATTERY_STATUS / SYS_STATUS report."""

    voltage_v: float
    cell_voltage_v: float
    n_cells: int
    current_a: float
    consumed_mah: float
    remaining_fraction: float
    time_remaining_s: float


class Battery:
    """State of charge integrated from the electrical current.

    Parameters
    ----------
    capacity_mah, n_cells, v_charged, v_empty
        Pack data (PX4 BAT1_* parameters).
    rotor_disc_area_m2
        Total disc area of the rotors (x500: 4 × π × 0.127² ≈ 0.2 m²).
    figure_of_merit, avionics_w, internal_resistance_ohm
        Efficiency, constant load and pack resistance.
    """

    def __init__(
        self,
        capacity_mah: float = 5000.0,
        n_cells: int = 4,
        v_charged: float = 4.05,
        v_empty: float = 3.6,
        rotor_disc_area_m2: float = 0.2,
        figure_of_merit: float = 0.5,
        avionics_w: float = 5.0,
        internal_resistance_ohm: float = 0.02,
    ) -> None:
        if capacity_mah <= 0 or n_cells < 1 or v_charged <= v_empty or rotor_disc_area_m2 <= 0:
            raise ValueError("non-physical battery parameters")
        self.capacity_mah = capacity_mah
        self.n_cells = n_cells
        self.v_charged = v_charged
        self.v_empty = v_empty
        self.disc_area_m2 = rotor_disc_area_m2
        self.figure_of_merit = figure_of_merit
        self.avionics_w = avionics_w
        self.r_int_ohm = internal_resistance_ohm
        self.consumed_mah = 0.0
        self.current_a = 0.0

    @property
    def remaining_fraction(self) -> float:
        """State of charge in [0, 1]."""
        return max(0.0, 1.0 - self.consumed_mah / self.capacity_mah)

    @property
    def depleted(self) -> bool:
        """The pack has delivered its whole capacity and can no longer power the motors."""
        return self.consumed_mah >= self.capacity_mah

    def open_circuit_voltage_v(self) -> float:
        """Pack voltage at no load for the current state of charge."""
        cell = self.v_empty + (self.v_charged - self.v_empty) * self.remaining_fraction
        return cell * self.n_cells

    def power_w(self, thrust_newton: float, motors_on: bool) -> float:
        """Electrical power for a total rotor thrust (momentum theory over the figure of merit)."""
        if not motors_on:
            return self.avionics_w
        t = max(0.0, thrust_newton)
        induced = t**1.5 / math.sqrt(2.0 * AIR_DENSITY_KG_M3 * self.disc_area_m2)
        return induced / self.figure_of_merit + self.avionics_w

    def step(self, dt_s: float, thrust_newton: float, motors_on: bool) -> None:
        """Drain the pack for ``dt_s`` seconds at the given thrust."""
        v = max(self.open_circuit_voltage_v(), 1e-3)
        self.current_a = self.power_w(thrust_newton, motors_on) / v
        self.consumed_mah += self.current_a * dt_s / 3.6  # A·s → mAh

    def reading(self) -> BatteryReading:
        """The pack as BATTERY_STATUS reports it."""
        v = self.open_circuit_voltage_v() - self.current_a * self.r_int_ohm
        remaining_mah = self.capacity_mah - self.consumed_mah
        t_rem = remaining_mah * 3.6 / self.current_a if self.current_a > 1e-6 else math.inf
        return BatteryReading(
            voltage_v=v,
            cell_voltage_v=v / self.n_cells,
            n_cells=self.n_cells,
            current_a=self.current_a,
            consumed_mah=self.consumed_mah,
            remaining_fraction=self.remaining_fraction,
            time_remaining_s=max(0.0, t_rem),
        )
