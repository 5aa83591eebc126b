"""Where missions run: this process, a local process pool (default), or Ray tasks.

Every executor takes the campaign and a list of mission indices and yields finished rows in
completion order; the rows themselves depend only on (campaign, index) (``runner``), so which
executor ran them, on how many workers, in what order, changes nothing but the timing columns.

* ``serial``: this process (debugging, and the reference in tests).
* ``pool``: ``concurrent.futures.ProcessPoolExecutor`` on the ``forkserver`` start method (never
  ``fork``: torch and numba threads do not survive a fork), one worker per core by default.
  Workers exit on their own when the campaign process dies (a parent watchdog), so a killed
  campaign leaves no orphans behind.
* ``ray``: one Ray task per chunk of missions, on a local Ray started for the run
  (``--ray``) or an existing cluster (``--ray ADDRESS``); each row records the node it ran on.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import threading
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any

from mission.campaign.config import Campaign, CampaignError
from mission.campaign.runner import run_mission, warm_worker

_WORKER_CAMPAIGN: Campaign | None = None


def _chunks(indices: Sequence[int], size: int) -> list[list[int]]:
    return [list(indices[i : i + size]) for i in range(0, len(indices), size)]


def run_serial(campaign: Campaign, indices: Sequence[int], chunk: int = 1) -> Iterator[list[dict]]:
    """Run missions here, one chunk at a time."""
    warm_worker(campaign)
    for part in _chunks(indices, max(1, chunk)):
        yield [run_mission(campaign, i) for i in part]


# ---- local process pool ------------------------------------------------------------------------


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a killed campaign stays a zombie until its shell reaps it: that is dead too
        with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
            return fh.read().rsplit(")", 1)[-1].split()[0] != "Z"
    except OSError:
        return True


def _watch_campaign(pid: int) -> None:
    # Workers are children of the forkserver, not of the campaign, and hold its liveness pipe
    # open themselves: without this they (and so the forkserver) would outlive a killed campaign.
    while True:
        time.sleep(0.5)
        if not _process_alive(pid):
            os._exit(0)


def _own_session() -> None:
    with contextlib.suppress(OSError):  # already a session/group leader: keep the session
        os.setsid()


def _pool_init(campaign: Campaign, campaign_pid: int) -> None:
    global _WORKER_CAMPAIGN
    _WORKER_CAMPAIGN = campaign
    # A session of its own per worker. With the kernel's autogroup scheduler (on by default,
    # /proc/sys/kernel/sched_autogroup_enabled) CPU is shared fairly between *sessions*: workers
    # left in the campaign's session split that one session's share, so on a loaded machine 2
    # workers got no more CPU than 1 (measured: 1 -> 2 workers 44-53 % efficient; 68-96 % with
    # this). Leaving the session loses nothing: SIGINT is ignored here anyway, and the watchdog
    # still ends the worker with the campaign.
    _own_session()
    threading.Thread(target=_watch_campaign, args=(campaign_pid,), daemon=True).start()
    warm_worker(campaign)


def _pool_task(indices: list[int]) -> list[dict[str, Any]]:
    assert _WORKER_CAMPAIGN is not None
    return [run_mission(_WORKER_CAMPAIGN, i) for i in indices]


def run_pool(
    campaign: Campaign, indices: Sequence[int], workers: int | None = None, chunk: int = 1
) -> Iterator[list[dict[str, Any]]]:
    """Run missions on a local process pool of ``workers`` processes (default: all cores)."""
    n = workers or os.cpu_count() or 1
    ctx = multiprocessing.get_context("forkserver")
    # The forkserver imports this module once; every worker forks from it warm.
    preload = ["mission.campaign.runner", "mission.plan.pipeline", "sim.vehicle", "scipy.signal"]
    if "dqn" in campaign.planners:
        preload.append("torch")  # imported once in the forkserver, not once per worker
    # Last: loads the compiled kernels once in the forkserver (one untimed A* mission), so no
    # worker pays ~1.3 s of CPU for them on its first mission (mission.campaign.preload).
    preload.append("mission.campaign.preload")
    ctx.set_forkserver_preload(preload)
    _start_forkserver_ignoring_sigint()
    parts = _chunks(indices, max(1, chunk))
    window = 2 * n
    init = (campaign, os.getpid())
    ex = ProcessPoolExecutor(n, mp_context=ctx, initializer=_pool_init, initargs=init)
    try:
        queue = iter(parts)
        running: set[Future[list[dict[str, Any]]]] = set()
        for part in queue:
            running.add(ex.submit(_pool_task, part))
            if len(running) >= window:
                break
        while running:
            finished, running = wait(running, return_when=FIRST_COMPLETED)
            for fut in finished:
                yield fut.result()
                nxt = next(queue, None)
                if nxt is not None:
                    running.add(ex.submit(_pool_task, nxt))
    finally:
        # On Ctrl-C (or any error) drop what is queued; the running missions are at most a
        # window of short tasks, and their rows are simply not recorded.
        ex.shutdown(wait=True, cancel_futures=True)


def _start_forkserver_ignoring_sigint() -> None:
    """Start the forkserver with SIGINT ignored: Ctrl-C is the campaign process's to handle (it
    stops the pool and keeps every finished row), and the forkserver and the workers it forks
    inherit the ignore instead of printing tracebacks from the middle of an import."""
    import signal
    from multiprocessing import forkserver

    if threading.current_thread() is not threading.main_thread():
        forkserver.ensure_running()
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        forkserver.ensure_running()
    finally:
        signal.signal(signal.SIGINT, old)


# ---- Ray ---------------------------------------------------------------------------------------


def _ray_task_body(campaign: Campaign, indices: list[int]) -> list[dict[str, Any]]:
    import ray

    global _WORKER_CAMPAIGN
    if _WORKER_CAMPAIGN is None:  # first task in this Ray worker process
        # A local Ray's workers live in the driver's session too (checked: same autogroup), so
        # they would share one CPU share like the pool's did; see ``_pool_init``.
        _own_session()
        warm_worker(campaign)
        _WORKER_CAMPAIGN = campaign
    node = ray.get_runtime_context().get_node_id()
    return [run_mission(campaign, i, node_id=node) for i in indices]


def ray_available() -> bool:
    """Whether the optional ``ray`` extra is installed."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def run_ray(
    campaign: Campaign,
    indices: Sequence[int],
    address: str | None = None,
    workers: int | None = None,
    chunk: int = 1,
) -> Iterator[list[dict[str, Any]]]:
    """Run missions as Ray tasks on a local Ray (``address`` None) or an existing cluster.

    A Ray this function started is shut down at the end; a connection made by the caller
    (``ray.is_initialized()``) is used as is and left open.
    """
    try:
        import ray
    except ImportError:
        raise CampaignError(
            "--ray needs the optional Ray extra: pip install -e \".[ray]\""
        ) from None
    started = False
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {
            "include_dashboard": False,
            "log_to_driver": False,
            "configure_logging": False,
        }
        if address:
            kwargs["address"] = address
        else:
            kwargs["num_cpus"] = workers or os.cpu_count() or 1
            kwargs["object_store_memory"] = 100 * 1024 * 1024
        try:
            ray.init(**kwargs)
        except (ConnectionError, RuntimeError, ValueError) as err:
            where = f"the Ray cluster at {address}" if address else "a local Ray"
            msg = str(err).splitlines()[0] if str(err) else type(err).__name__
            raise CampaignError(f"could not start/connect {where}: {msg}") from None
        started = True
    try:
        task = ray.remote(num_cpus=1, max_retries=3)(_ray_task_body).options(
            scheduling_strategy="SPREAD"
        )
        ref = ray.put(campaign)
        parts = _chunks(indices, max(1, chunk))
        total_cpus = int(ray.cluster_resources().get("CPU", 1))
        window = 2 * max(1, total_cpus)
        queue = iter(parts)
        running = []
        for part in queue:
            running.append(task.remote(ref, part))
            if len(running) >= window:
                break
        while running:
            done, running = ray.wait(running, num_returns=1)
            for obj in done:
                yield ray.get(obj)
                nxt = next(queue, None)
                if nxt is not None:
                    running.append(task.remote(ref, nxt))
    finally:
        if started:
            ray.shutdown()
