"""Realistic sensors for the simulated drive and `cranegw simulate`: quantisation, noise, latency."""

from __future__ import annotations

import dataclasses
import math
import random
from collections import deque
from typing import NamedTuple

from cranegw.config import SensorConfig


class Measurement(NamedTuple):
    """What one axis's sensors report at one instant."""

    position_m: float                # encoder position of the axis, m
    swing_angle_rad: float           # payload swing in the axis direction, rad
    swing_rate_rad_s: float | None   # None when the sensor has no rate channel


class Sensors:
    """Turns the true crane state into what the encoder and the swing sensor report.

    `sample(t, …)` records a sample taken at t; `read(t)` returns the newest `Measurement` delivered by t
    (samples arrive `latency_s` after they were taken), or None before the first one arrives.
    """

    def __init__(self, cfg: SensorConfig, with_rate: bool = True):
        self.cfg = cfg
        self.with_rate = with_rate
        self._rng = random.Random(cfg.noise_seed)
        self._angle_quantum = math.radians(cfg.angle_resolution_deg)
        self._angle_noise = math.radians(cfg.angle_noise_deg)
        self._angle_offset = math.radians(cfg.angle_offset_deg)
        self._queue: deque[tuple[float, Measurement]] = deque()
        self._latest: Measurement | None = None

    @staticmethod
    def _quantise(value: float, quantum: float) -> float:
        return round(value / quantum) * quantum

    def sample(self, t: float, trolley_position: float, swing_angle: float, swing_rate: float) -> None:
        c = self.cfg
        x = trolley_position + (self._rng.gauss(0.0, c.position_noise_m) if c.position_noise_m else 0.0)
        th = swing_angle + self._angle_offset
        if self._angle_noise:
            th += self._rng.gauss(0.0, self._angle_noise)
        rate = self._quantise(swing_rate, c.rate_resolution_rad_s) if self.with_rate else None
        reading = Measurement(self._quantise(x, c.encoder_resolution_m), self._quantise(th, self._angle_quantum), rate)
        self._queue.append((t + c.latency_s, reading))

    def read(self, t: float) -> Measurement | None:
        while self._queue and self._queue[0][0] <= t + 1e-12:
            self._latest = self._queue.popleft()[1]
        return self._latest


def for_axis(cfg: SensorConfig, axis_index: int) -> SensorConfig:
    """Each axis's sensors draw their own noise: the first axis keeps the configured seed, the next add one; the
    zero offset is the first axis's (θx)."""
    if axis_index == 0:
        return cfg
    return dataclasses.replace(cfg, noise_seed=(cfg.noise_seed + axis_index) % 2**32, angle_offset_deg=0.0)
