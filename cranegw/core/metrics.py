"""When a move is settled, and the paper's Table-I indices: one implementation for everyone.

`SettleRule` is the one settle rule: the gateway ends a move by it (live, with a hold time), and the
Table-I indices measure a record by its bands (after the fact). Its bands are the config's
`planner.settle_tolerance_m` and `planner.settle_swing_deg` (0.5°, the paper's swing band).

Definitions (Sun & Fang 2013, Table I and its text):
- xf: the final trolley position; final error xf − target.
- θmax: max |θ| over the record.
- tsp: the moment after which |θ(t)| is within the swing band for good (0 if it never leaves it).
- tst: the moment after which the trolley stays within the position band of xf for good.
- ts = max(tsp, tst).
"For good" is all a record can show, so an index is only given when the record proves it (else None):
- the band holds from that moment to the last sample, and the record goes on for at least the rule's
  `proof_s` after it: half a swing period π·√(l/g) at the longest rope of the crane (and at least the
  hold time). A free swing whose amplitude exceeds the band leaves the band within any half period (its
  peaks are half a period apart), so a record cut short, or one ending as the swing passes through zero,
  gives no tsp;
- for tst, the move reached its target: |xf − target| within the position band.
`settled` is whether ts is given: the move reached its target and settled within its record.
- Fa,max: max |Fa|; ∫Fa² dt over the record (trapezoidal; the paper integrates 0–15 s).
- residual swing: max |θ| over the last 3 s of the record.
Times are measured from the start of the record (the move's start).

Force at standstill (issue 18), from ts to the end of the record: the total variation Σ|ΔFa| per 6 s, and
the reversals, the times Fa swings from beyond +0.05 N to beyond −0.05 N or back.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from cranegw.config import Config, rope_range

RESIDUAL_WINDOW_S = 3.0
STANDSTILL_NORM_S = 6.0
STANDSTILL_MIN_S = 1.0
# A reversal smaller than ±0.05 N (about 1 % of the paper's Coulomb friction fr0 = 4.4 N) does not overcome
# the friction that keeps the drive train in contact, so it does not cross the gearbox backlash; the PD's
# one-count steps (kp·10 µm = 2.5 mN) and the payload's reaction to a 0.05° swing (m·g·θ = 9 mN) stay below.
REVERSAL_BAND_N = 0.05


@dataclass(frozen=True)
class SettleRule:
    """A move is settled once trolley and plan are within `position_tolerance_m` of the target, the swing
    within `swing_deg` and the trolley slower than `speed_m_s`, all held for `hold_s` (live). A record proves
    a settling time when it goes on for `proof_s` after it (the module's docstring)."""

    position_tolerance_m: float
    swing_deg: float
    speed_m_s: float = 0.005
    hold_s: float = 0.3
    proof_s: float = dataclasses.field(kw_only=True)

    @classmethod
    def from_config(cls, cfg: Config) -> SettleRule:
        """The config's bands; `proof_s` half the swing period at the longest rope: the hoist's range, the
        configured rope or the simulated plant's."""
        longest = max(rope_range(cfg)[1], cfg.sim.plant(cfg.crane).rope_length_m)
        planner, hold = cfg.planner, cls.hold_s
        return cls(planner.settle_tolerance_m, planner.settle_swing_deg,
                   proof_s=max(hold, math.pi * math.sqrt(longest / cfg.crane.gravity_m_s2)))

    def holds(self, position_m: float, planned_m: float, target_m: float, swing_angle_rad: float,
              velocity_m_s: float) -> bool:
        """The settle criteria at one instant (without the hold time)."""
        tol = self.position_tolerance_m
        return (abs(position_m - target_m) <= tol and abs(planned_m - target_m) <= tol
                and abs(math.degrees(swing_angle_rad)) <= self.swing_deg and abs(velocity_m_s) <= self.speed_m_s)


class SettleTimer:
    """The hold time of a `SettleRule`, fed one instant at a time (time passed in, s)."""

    def __init__(self, rule: SettleRule):
        self.rule = rule
        self._since: float | None = None

    def reset(self) -> None:
        self._since = None

    def update(self, now: float, holds: bool) -> bool:
        """True once the criteria have held for the rule's hold time."""
        if not holds:
            self._since = None
            return False
        if self._since is None:
            self._since = now
        return now - self._since >= self.rule.hold_s


@dataclass(frozen=True)
class MoveMetrics:
    xf_m: float
    final_error_m: float
    theta_max_deg: float
    tsp_s: float | None
    tst_s: float | None
    ts_s: float | None
    force_max_n: float
    force_sq_integral_n2s: float
    residual_swing_deg: float
    settled: bool                             # ts is given: reached the target and settled within the record
    rope_length_min_m: float | None = None    # a crane with a hoist: the rope's range over the move
    rope_length_max_m: float | None = None

    def as_dict(self) -> dict[str, float | bool | None]:
        out = asdict(self)
        if self.rope_length_min_m is None:
            del out["rope_length_min_m"], out["rope_length_max_m"]
        return out


def rope_extent(rope_length_m: Sequence[float] | None) -> dict[str, float]:
    """{rope_length_min_m, rope_length_max_m} of sampled rope lengths; {} without a hoist."""
    if rope_length_m is None:
        return {}
    rope = np.asarray(rope_length_m, dtype=float)
    if rope.size == 0 or not np.all(np.isfinite(rope)):
        raise ValueError("metrics need finite rope lengths")
    return {"rope_length_min_m": float(np.min(rope)), "rope_length_max_m": float(np.max(rope))}


def _settle_time(t: np.ndarray, inside: np.ndarray, proof_s: float) -> float | None:
    """The first time (s from the record's start) after which `inside` holds to the end, if the record goes on
    for `proof_s` after it; None otherwise."""
    if not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    since = 0.0 if outside.size == 0 else float(t[outside[-1] + 1] - t[0])
    return since if t[-1] - t[0] - since >= proof_s - 1e-9 else None


def move_metrics(time_s: Sequence[float], trolley_position_m: Sequence[float], swing_angle_rad: Sequence[float],
                 force_n: Sequence[float], target_m: float, settle: SettleRule,
                 rope_length_m: Sequence[float] | None = None) -> MoveMetrics:
    """Table-I indices of one move from sampled signals (all the same length, time ascending); the bands of
    tsp and tst are those of `settle`; with `rope_length_m`, the rope's range too."""
    t = np.asarray(time_s, dtype=float)
    x = np.asarray(trolley_position_m, dtype=float)
    th = np.degrees(np.asarray(swing_angle_rad, dtype=float))
    f = np.asarray(force_n, dtype=float)
    if not (t.size == x.size == th.size == f.size) or t.size < 2:
        raise ValueError("metrics need at least two samples of equal-length signals")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x)) and np.all(np.isfinite(th)) and np.all(np.isfinite(f))):
        raise ValueError("metrics need finite signals")
    if np.any(np.diff(t) <= 0):
        raise ValueError("metrics need strictly ascending time")
    xf = float(x[-1])
    tol = settle.position_tolerance_m
    tsp = _settle_time(t, np.abs(th) <= settle.swing_deg, settle.proof_s)
    tst = _settle_time(t, np.abs(x - xf) <= tol, settle.proof_s) if abs(xf - target_m) <= tol else None
    ts = None if tsp is None or tst is None else max(tsp, tst)
    tail = t >= t[-1] - RESIDUAL_WINDOW_S
    return MoveMetrics(
        xf_m=xf,
        final_error_m=xf - target_m,
        theta_max_deg=float(np.max(np.abs(th))),
        tsp_s=tsp,
        tst_s=tst,
        ts_s=ts,
        force_max_n=float(np.max(np.abs(f))),
        force_sq_integral_n2s=float(np.sum(0.5 * (f[1:] ** 2 + f[:-1] ** 2) * np.diff(t))),
        residual_swing_deg=float(np.max(np.abs(th[tail]))),
        settled=ts is not None,
        **rope_extent(rope_length_m),
    )


def path_deviation(positions: Sequence[Sequence[float]], start: Sequence[float], target: Sequence[float]) -> float:
    """The largest distance (m) of the points (one sequence per axis) from the segment start → target."""
    p = np.asarray(positions, dtype=float).T
    a, b = np.asarray(start, dtype=float), np.asarray(target, dtype=float)
    ab = b - a
    length2 = float(ab @ ab)
    s = np.clip((p - a) @ ab / length2, 0.0, 1.0) if length2 > 0.0 else np.zeros(len(p))
    return float(np.max(np.linalg.norm(p - (a + s[:, None] * ab), axis=1)))


@dataclass(frozen=True)
class PlanarMetrics:
    """The Table-I indices of a move of several axes. The shared ones are planar: `final_error_m` is the
    distance to the target, `theta_max_deg` and `residual_swing_deg` the swing magnitude √(θx² + θy²), `ts_s`
    the moment the magnitude and every axis have settled; `force_max_n` is the largest of any axis,
    `force_sq_integral_n2s` their sum; `path_deviation_max_m` the largest distance from the straight line
    start → target; `settled` whether ts is given. `axes` holds each axis's own indices."""

    xf_m: tuple[float, ...]
    final_error_m: float
    theta_max_deg: float
    tsp_s: float | None
    tst_s: float | None
    ts_s: float | None
    force_max_n: float
    force_sq_integral_n2s: float
    residual_swing_deg: float
    settled: bool
    path_deviation_max_m: float
    axes: dict[str, MoveMetrics]
    rope_length_min_m: float | None = None
    rope_length_max_m: float | None = None

    def as_dict(self) -> dict:
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "axes"
               and not (f.name.startswith("rope_") and getattr(self, f.name) is None)}
        out["xf_m"] = list(self.xf_m)
        out["axes"] = {name: m.as_dict() for name, m in self.axes.items()}
        return out


def planar_metrics(time_s: Sequence[float], axes: Sequence[str],
                   series: Sequence[tuple[Sequence[float], Sequence[float], Sequence[float]]],
                   targets: Sequence[float], settle: SettleRule, rope_length_m: Sequence[float] | None = None
                   ) -> PlanarMetrics:
    """`PlanarMetrics` of sampled signals: `series` holds per axis its positions, its swing angles (in its
    direction) and its forces."""
    per_axis = {name: move_metrics(time_s, x, th, f, target, settle)
                for name, (x, th, f), target in zip(axes, series, targets, strict=True)}
    t = np.asarray(time_s, dtype=float)
    magnitude = np.hypot(*(np.asarray(th, dtype=float) for _, th, _ in series))
    whole = move_metrics(t, np.zeros_like(t), magnitude, np.zeros_like(t), 0.0, settle)
    xf = tuple(m.xf_m for m in per_axis.values())
    tst = [m.tst_s for m in per_axis.values()]
    tst_all = None if any(v is None for v in tst) else max(tst)
    ts = None if whole.tsp_s is None or tst_all is None else max(whole.tsp_s, tst_all)
    return PlanarMetrics(
        xf_m=xf, final_error_m=math.dist(xf, targets), theta_max_deg=whole.theta_max_deg, tsp_s=whole.tsp_s,
        tst_s=tst_all, ts_s=ts,
        force_max_n=max(m.force_max_n for m in per_axis.values()),
        force_sq_integral_n2s=sum(m.force_sq_integral_n2s for m in per_axis.values()),
        residual_swing_deg=whole.residual_swing_deg, settled=ts is not None,
        path_deviation_max_m=path_deviation([x for x, _, _ in series], [x[0] for x, _, _ in series], targets),
        axes=per_axis, **rope_extent(rope_length_m))


PAPER_TABLE_I = {
    "proposed (Sun & Fang 2013, experiment)": {"xf_m": 0.598, "theta_max_deg": 1.63, "ts_s": 7.5,
                                                "force_max_n": 11.56, "force_sq_integral_n2s": 118.60},
    "kinematic-coupling planning (Sun et al. 2012, experiment)": {
        "xf_m": 0.596, "theta_max_deg": 2.12, "ts_s": 6.1, "force_max_n": 15.08, "force_sq_integral_n2s": 279.26},
}


def format_value(value: float | None, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    return f"{value:.{digits}f}"


@dataclass(frozen=True)
class StandstillForce:
    """The drive force once a move has settled: total variation per 6 s (N) and reversals beyond ±0.05 N."""

    variation_n_per_6s: float | None
    reversals: int | None

    def as_dict(self) -> dict[str, float | int | None]:
        return asdict(self)


def force_reversals(force_n: Sequence[float], band_n: float = REVERSAL_BAND_N) -> int:
    """How often the force swings from ≥ +band to ≤ −band or back (a Schmitt trigger on its sign)."""
    count, side = 0, 0
    for f in force_n:
        now = 1 if f >= band_n else -1 if f <= -band_n else 0
        if now and side and now != side:
            count += 1
        if now:
            side = now
    return count


def standstill_force(time_s: Sequence[float], force_n: Sequence[float], settle_time_s: float | None
                     ) -> StandstillForce:
    """The force from the settling time ts (s from the record's start) to the end; None when the move never
    settled or settled less than a second before the end."""
    t = np.asarray(time_s, dtype=float)
    f = np.asarray(force_n, dtype=float)
    if settle_time_s is None or t[-1] - t[0] - settle_time_s < STANDSTILL_MIN_S:
        return StandstillForce(None, None)
    window = f[t - t[0] >= settle_time_s - 1e-9]
    span = t[-1] - t[0] - settle_time_s
    return StandstillForce(float(np.sum(np.abs(np.diff(window)))) * STANDSTILL_NORM_S / span,
                           force_reversals(window.tolist()))


@dataclass(frozen=True)
class ReleaseMetrics:
    """The release test of manual mode: the operator lets go at full speed (`release_s`); the trolley stops;
    the load's sway s = l·sin θ (magnitude over the axes) must stay within a band after the stop.

    `stop_s`: when every axis has arrived (first within `position_tolerance_m` of where it ends);
    `in_band_s`: from that stop until |s| stays within `band_m` (0: already within at the stop);
    `release_to_band_s`: from the release to the same moment; `sway_after_stop_m`: the largest |s| after the
    stop, and `swing_after_stop_deg` that as an angle; `limit_overshoot_m`: how far any axis went past a soft
    travel limit (0: never); `stopping_distance_m`: how far the trolley travelled from the release on (the
    distance over the axes)."""

    release_s: float
    stop_s: float
    stop_after_release_s: float
    stopping_distance_m: float
    in_band_s: float
    release_to_band_s: float
    sway_after_stop_m: float
    swing_after_stop_deg: float
    band_m: float
    limit_overshoot_m: float


def release_metrics(time_s: Sequence[float], positions_m: Sequence[Sequence[float]],
                    swing_angles_rad: Sequence[Sequence[float]], rope_length_m: float, release_s: float,
                    band_m: float, position_tolerance_m: float,
                    travel_limits_m: Sequence[tuple[float, float]]) -> ReleaseMetrics:
    """`ReleaseMetrics` of sampled signals: per axis its positions and its swing angles (in its direction)."""
    t = np.asarray(time_s, dtype=float)
    after = t >= release_s
    if not after.any():
        raise ValueError(f"no samples after the release at {release_s:g} s")
    stop = release_s
    released = int(np.argmax(after))
    distance = math.hypot(*(float(np.asarray(x, dtype=float)[-1] - np.asarray(x, dtype=float)[released])
                            for x in positions_m))
    for x in positions_m:
        x = np.asarray(x, dtype=float)
        arrived = np.nonzero(after & (np.abs(x - x[-1]) <= position_tolerance_m))[0]
        stop = max(stop, float(t[arrived[0]]) if arrived.size else float(t[-1]))
    magnitude = np.hypot(*(np.asarray(th, dtype=float) for th in swing_angles_rad)) \
        if len(swing_angles_rad) > 1 else np.abs(np.asarray(swing_angles_rad[0], dtype=float))
    sway = rope_length_m * np.sin(magnitude)
    outside = np.nonzero((t >= release_s) & (sway > band_m))[0]
    band_at = float(t[min(outside[-1] + 1, t.size - 1)]) if outside.size else release_s
    after_stop = t >= stop
    overshoot = 0.0
    for x, (low, high) in zip(positions_m, travel_limits_m, strict=True):
        x = np.asarray(x, dtype=float)
        overshoot = max(overshoot, float(np.max(x - high)), float(np.max(low - x)))
    largest = float(np.max(sway[after_stop]))
    return ReleaseMetrics(release_s, stop, stop - release_s, distance, max(0.0, band_at - stop), band_at - release_s,
                          largest, math.degrees(math.asin(min(1.0, largest / rope_length_m))), band_m,
                          max(0.0, overshoot))
