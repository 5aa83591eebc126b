"""The built-in vehicle through the impairment relay, driven by pymavlink clients the way QGC and
MAVProxy drive it: a 100-item mission uploads and downloads intact through 20 % loss each way,
and the parameter download completes by re-requesting missing indices (issue 12).

Topology: vehicle (udpout) -> relay listen -> GCS (udpin); answers go back the same way.
Wall-time bounds are the issue's targets (15 s for the mission round trip); the figures
themselves are measured by ``bench/links_impaired.py``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest
from gcs_clients import Gcs, M, download_mission, download_params, item_int, upload_mission

from links.impair import Impairment, ImpairmentRelay
from sim.autopilot import Autopilot, AutopilotConfig
from sim.params import DEFAULT_PARAMS as PARAMS

pytestmark = pytest.mark.system


class ImpairedRig:
    def __init__(self, loss: float, seed: int) -> None:
        self.gcs = Gcs()
        self.relay = ImpairmentRelay(
            "127.0.0.1:0", f"127.0.0.1:{self.gcs.port}", Impairment(loss=loss), seed=seed
        ).start()
        host, port = self.relay.listen_address
        self.ap = Autopilot(AutopilotConfig(links=(f"{host}:{port}",), speed=1.0))
        self.ap.start()
        self.gcs.wait_heartbeat()

    def close(self) -> None:
        self.ap.stop()
        self.relay.stop()
        self.gcs.close()


@pytest.fixture
def rig_20() -> Iterator[ImpairedRig]:
    rig = ImpairedRig(0.2, seed=12)
    yield rig
    rig.close()


def _mission(n: int) -> list:
    # a lawnmower of n waypoints around the PX4 SITL home, every field distinct per item
    lat0, lon0 = 473977420, 85455940
    return [
        item_int(i, lat0 + 900 * (i // 2), lon0 + (1300 if (i // 2) % 2 == i % 2 else 0), 10.0 + i)
        for i in range(n)
    ]


def test_100_item_mission_round_trip_through_20_percent_loss_each_way(rig_20) -> None:
    items = _mission(100)
    up = upload_mission(rig_20.gcs, items, deadline_s=30.0)
    assert up.result == M.MAV_MISSION_ACCEPTED
    down = download_mission(rig_20.gcs, deadline_s=30.0)
    assert up.seconds + down.seconds <= 15.0, (up.seconds, down.seconds)
    assert len(down.items) == 100
    for sent, got in zip(items, down.items, strict=True):
        for f in ("seq", "frame", "command", "autocontinue", "x", "y", "param1", "param2"):
            assert getattr(got, f) == getattr(sent, f), f
        assert got.z == pytest.approx(sent.z, abs=0.0) and math.isnan(got.param4)
    stored = rig_20.ap.mission.stored[0]
    assert [it.x for it in stored] == [it.x for it in items]
    # the link really was lossy both ways, and the protocol had to work for it
    c_down, c_up = rig_20.relay.counters("to"), rig_20.relay.counters("from")
    for c in (c_down, c_up):
        assert c.dropped > 0.1 * c.received
    assert down.retries > 0


def test_parameter_download_complete_through_20_percent_loss(rig_20) -> None:
    got, t = download_params(rig_20.gcs, deadline_s=40.0)
    assert sorted(got) == list(range(len(PARAMS)))
    assert t.retries > 0  # some PARAM_VALUE were lost and re-requested by index
    for idx, msg in got.items():
        assert msg.param_id == PARAMS[idx].name
        assert msg.param_count == len(PARAMS)
    c = rig_20.relay.counters("to")
    assert c.dropped > 0.1 * c.received
