"""The simulated crane behind every simulated drive: the nonlinear model, its gust and its sensors.

One plant per simulated crane, whatever protocol its nodes speak: `advance(forces, duration)` integrates
the model (`cranegw.core.physics.crane_model`: the 2-D crane for one axis, the 3-D crane for two) with one
force per axis held, applying the configured gust on the way, and samples each axis's sensors
(`cranegw.core.sensors`: quantised, optionally noisy and late); `readings()` is what they report. A crane
with a hoist also has its hoist encoder: `rope_reading` (m, quantised by sim.sensors.rope_length_resolution_m).
"""

from __future__ import annotations

from cranegw.config import Config, axis_names, axis_sensors
from cranegw.core.physics import CraneModel, CraneModel3D, crane_model
from cranegw.core.sensors import Measurement, Sensors, for_axis


class Plant:
    def __init__(self, cfg: Config, with_rate: bool):
        self.cfg = cfg
        self.axes = axis_names(cfg)
        self.model: CraneModel | CraneModel3D = crane_model(cfg)
        self.sensors = [Sensors(for_axis(axis_sensors(cfg, axis), i), with_rate) for i, axis in enumerate(self.axes)]
        self._gust_done = cfg.sim.gust_time_s is None
        self._rope_quantum = cfg.sim.sensors.rope_length_resolution_m
        self.rope_reading: float | None = None
        self._sample()

    @property
    def t(self) -> float:
        return self.model.t

    def advance(self, forces: tuple[float, ...], duration: float) -> None:
        """Physics for `duration` s with one force per axis (N) held; the gust (if configured) on the way."""
        gust = self.cfg.sim.gust_time_s
        model = self.model
        t0 = model.t
        if not self._gust_done and gust is not None and t0 <= gust < t0 + duration:
            if gust > t0:
                model.apply(forces, gust - t0)
            model.impulse(self.cfg.sim.gust_impulse_n_s, self.cfg.sim.gust_impulse_y_n_s)
            self._gust_done = True
            model.apply(forces, t0 + duration - model.t)
        else:
            model.apply(forces, duration)
        self._sample()

    def _sample(self) -> None:
        t = self.model.t
        for sensor, (position, _, angle, rate) in zip(self.sensors, self.model.axis_states(), strict=True):
            sensor.sample(t, position, angle, rate)
        if self.model.hoist is not None:
            self.rope_reading = round(self.model.rope_length / self._rope_quantum) * self._rope_quantum

    def readings(self) -> list[Measurement | None]:
        """Each axis's newest delivered sensor reading (None while a late sensor has delivered nothing yet)."""
        t = self.model.t
        return [sensor.read(t) for sensor in self.sensors]
