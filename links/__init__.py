"""uavmission.links: the wire and the logs.

MAVLink endpoints (vehicle side and ground side), MCAP telemetry logging and replay.
Imports neither ``sim`` nor ``mission``.
"""
