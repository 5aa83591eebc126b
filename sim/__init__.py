"""uavmission.sim: the built-in quadrotor.

Dynamics (Lie group variational integrator), control (eq. 25 thrust law, finite-time stable
attitude law), mixer, vehicle logic and its MAVLink endpoint. Never imports ``mission``.
"""
