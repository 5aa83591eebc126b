"""Fixtures of the vehicle tests (helpers live in ``vehicle_rig``, a uniquely named module)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest
from vehicle_rig import VehicleRig


@pytest.fixture
def rig_factory() -> Iterator[Callable[..., VehicleRig]]:
    rigs: list[VehicleRig] = []

    def make(speed: float = 4.0, **cfg: Any) -> VehicleRig:
        rig = VehicleRig(speed, **cfg)
        rigs.append(rig)
        return rig

    yield make
    for r in rigs:
        r.close()
