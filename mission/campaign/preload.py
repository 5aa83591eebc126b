"""Imported by the local pool's forkserver (``executors.run_pool``): warms it before it forks.

Importing this module loads every compiled (numba) kernel an offline mission uses, from
numba's cache or by compiling them, and flies one untimed A* mission of the shipped example
campaign, in the forkserver. Every pool worker is forked from it with those kernels already in
memory: measured, a worker's first mission cost ~1.3 s of CPU (numba cache loads and lazy
imports), once per worker and inside the campaign's wall time; now it is paid once per pool.
Nothing that starts threads runs here (no torch operation, no numba ``parallel``), so the fork
that follows stays safe; the DQN model and torch are still warmed in each worker
(``runner.warm_worker``). A failure here only costs the warm-up: the workers warm themselves.
"""

from __future__ import annotations

from mission.campaign.runner import warm_process

warm_process()
