"""Shared fixtures: a seeded generator, free loopback UDP ports, the shared/ folder."""

from __future__ import annotations

import os

# pymavlink's mavutil picks its dialect (MAVLink 1 or 2) once, at import, from MAVLINK20; mavwp
# reads the variable again at every load. Test helpers set it at import (vehicle_rig,
# gcs_clients), so a module that imported mavutil before them
# (tests/mission/ground/test_fly_dialect.py) left a MAVLink 1 mavutil under MAVLINK20=1 and
# mavwp's loader failed in a full run. Set it here, before any test module is imported, so
# the whole suite sees one dialect.
os.environ.setdefault("MAVLINK20", "1")

import socket
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def free_udp_port() -> int:
    return _free_udp_port()


@pytest.fixture
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.skip("../shared is not present beside the checkout")
    return SHARED
