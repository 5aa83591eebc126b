"""uavmission.mission: what to fly.

Maps, waypoint planners (DQN and exact search), the discrete-time optimal trajectory generator
(paper Section III), mission files and the command-line interface. Depends on ``sim`` and
``links`` only through the CLI composition root and the flight session.
"""

__version__ = "0.1.0"
