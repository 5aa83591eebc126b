"""Discrete-time optimal trajectory generation through waypoints (paper Section III)."""
