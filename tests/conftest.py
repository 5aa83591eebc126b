"""Shared fixtures: a seeded generator, free loopback UDP ports, the shared/ folder."""

from __future__ import annotations

import os

# pymavlink's mavutil chooses its dialect module (MAVLink 1 or 2) from MAVLINK20 when it is first
# imported, and mavwp/mavutil build messages by that same flag later: set it once, before any test
# module imports pymavlink, so the suite never mixes a v1.0 module with v2 message arguments.
os.environ["MAVLINK20"] = "1"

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
