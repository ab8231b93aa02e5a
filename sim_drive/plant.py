"""The simulated crane behind every simulated drive: the nonlinear model, its gust and its sensors.

One plant per simulated crane, whatever protocol its nodes speak: `advance(force, duration)` integrates
the model (`cranegw.core.physics`) with the force held, applying the configured gust on the way, and samples
the sensors (`cranegw.core.sensors`: quantised, optionally noisy and late); `reading()` is what they report.
"""

from __future__ import annotations

import math

from cranegw.config import Config
from cranegw.core.physics import CraneModel
from cranegw.core.sensors import Measurement, Sensors


class Plant:
    def __init__(self, cfg: Config, with_rate: bool):
        self.cfg = cfg
        self.model = CraneModel(cfg.sim.plant(cfg.crane), cfg.sim.model_step_s, math.radians(cfg.sim.initial_swing_deg))
        self.sensors = Sensors(cfg.sim.sensors, with_rate)
        self._gust_done = cfg.sim.gust_time_s is None
        self.sensors.sample(0.0, self.model.trolley_position, self.model.swing_angle, self.model.swing_rate)

    @property
    def t(self) -> float:
        return self.model.t

    def advance(self, force: float, duration: float) -> None:
        """Physics for `duration` s with `force` (N) held; the gust (if configured) on the way."""
        gust = self.cfg.sim.gust_time_s
        t0 = self.model.t
        if not self._gust_done and gust is not None and t0 <= gust < t0 + duration:
            if gust > t0:
                self.model.advance(force, gust - t0)
            self.model.payload_impulse(self.cfg.sim.gust_impulse_n_s)
            self._gust_done = True
            self.model.advance(force, t0 + duration - self.model.t)
        else:
            self.model.advance(force, duration)
        m = self.model
        self.sensors.sample(m.t, m.trolley_position, m.swing_angle, m.swing_rate)

    def reading(self) -> Measurement | None:
        return self.sensors.read(self.model.t)
