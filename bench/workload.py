"""The benchmarks' crane at work: `sim_drive.rig.CoreRig`, moved to a new random target every 10 s.

One workload for the one-hour log of `bench.replay` and the size and writer figures of `bench.logging`,
so that their bytes per hour describe the same run.
"""

from __future__ import annotations

import random

from cranegw.config import Config
from devtools.harness import CoreRig

RETARGET_S = 10.0
TARGET_RANGE_M = (0.0, 1.5)


class BusyCrane:
    """`step()` advances one period; every `RETARGET_S` the operator enables and sends a new target."""

    def __init__(self, cfg: Config | None = None, seed: int = 7):
        self.rig = CoreRig(cfg or Config())
        self._rng = random.Random(seed)
        self._next_move = 0.5

    def step(self) -> None:
        rig = self.rig
        if rig.t >= self._next_move:
            rig.request("enable")
            rig.request("move", round(self._rng.uniform(*TARGET_RANGE_M), 3))
            self._next_move += RETARGET_S
        rig.step()

    def ticks_in(self, hours: float) -> int:
        return round(hours * 3600 / self.rig.period)
