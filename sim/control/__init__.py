"""Controllers (no I/O): eq. 25 thrust law + desired attitude (``position``), the finite-time
stable attitude law on SO(3) (``attitude``), and their gains (``gains``)."""

from sim.control.gains import ControllerGains

__all__ = ["ControllerGains"]
