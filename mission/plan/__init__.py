"""Waypoint planning (paper Section II): grid world, exact search and the DQN planner."""
