"""The offline pipeline behind ``plan`` and ``simulate``, callable without the CLI.

* :mod:`mission.offline.plandoc` -- waypoints -> the optimal trajectory and the baselines,
  packaged as one plan.json document.
* :mod:`mission.offline.tracking` -- a plan's trajectories tracked by the simulated quadrotor
  (``sim.vehicle``), with tracking and thrust metrics.
* :mod:`mission.offline.figures` -- the paper's figures of both as PNG files.
"""
