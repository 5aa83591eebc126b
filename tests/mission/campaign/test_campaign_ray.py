"""The Ray executor on a real two-node local cluster: work spreads over nodes, rows equal serial."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from campaign_helpers import deterministic

from mission.campaign import load_campaign, load_results, run_campaign

ray = pytest.importorskip("ray")
from ray.cluster_utils import Cluster  # noqa: E402

UAVMISSION = Path(sys.executable).parent / "uavmission"
STORE = 80 * 1024 * 1024  # the smallest object store Ray accepts is 75 MiB


@pytest.fixture(scope="module")
def cluster():
    c = Cluster(
        initialize_head=True,
        head_node_args={"num_cpus": 1, "object_store_memory": STORE, "include_dashboard": False},
    )
    c.add_node(num_cpus=1, object_store_memory=STORE)
    c.wait_for_nodes()
    yield c
    if ray.is_initialized():
        ray.shutdown()
    c.shutdown()


@pytest.mark.system
def test_ray_cluster_spreads_work_and_matches_serial(
    cluster, small_campaign_file: Path, serial_rows: list[dict], tmp_path: Path
) -> None:
    # The existing-cluster path as a user takes it: a separate `campaign run --ray-address`.
    out = tmp_path / "ray"
    cmd = [str(UAVMISSION), "campaign", "run", str(small_campaign_file), "--out", str(out),
           "--ray-address", cluster.address, "--chunk", "2", "--quiet"]
    done = subprocess.run(cmd, env=dict(os.environ, OMP_NUM_THREADS="1"), capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    rows = load_results(out).to_pylist()
    assert deterministic(rows) == deterministic(serial_rows)
    ray.init(address=cluster.address)
    nodes = {n["NodeID"] for n in ray.nodes() if n["Alive"]}
    used = {r["node_id"] for r in rows}
    assert len(nodes) == 2 and used == nodes  # every row ran on a cluster node, both were used


@pytest.mark.system
def test_ray_in_process_connection_equals_pool(
    cluster, small_campaign_file: Path, serial_rows: list[dict], tmp_path: Path
) -> None:
    # A driver already connected (ray.is_initialized()) is used as is and left open.
    if not ray.is_initialized():
        ray.init(address=cluster.address)
    c = load_campaign(small_campaign_file)
    run_campaign(c, tmp_path / "ray", executor="ray", chunk=1, progress=False, limit=12)
    assert ray.is_initialized()
    run_campaign(c, tmp_path / "pool", executor="pool", workers=2, progress=False, limit=12)
    a = load_results(tmp_path / "ray").to_pylist()
    b = load_results(tmp_path / "pool").to_pylist()
    assert deterministic(a) == deterministic(b) == deterministic(serial_rows[:12])
