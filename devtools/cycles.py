"""Cycles over no-go zones on the simulated crane, for the tests and the benchmark of issue 26.

The gateway and the simulated drive frame by frame (`devtools.harness.CoreRig`, lockstep): every leg goes
through the gateway's `move` (`Gateway.start_leg`: planned over the zones, or refused naming the zone), and
`LoadWatch` measures the simulated load every tick, swinging on its rope, against every zone:
`random_cycles` runs seeded random cycles with random zones and targets on a crane and counts the ticks in
which the load was within a zone's margin.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import Any

from cranegw.config import Config, axis_limits, axis_names, with_overrides
from cranegw.core.zones import clearance, load_point
from cranegw.gateway import GatewayState
from devtools.harness import CoreRig


class LoadWatch:
    """Per tick of a rig: the simulated load's point, its smallest spare (clearance − margin, m) to the zones in
    force, and its swing magnitude (rad)."""

    def __init__(self, rig: CoreRig):
        self.rig = rig
        self.height = rig.cfg.crane.suspension_height_m
        self.smallest_spare_m = math.inf
        self.closest: tuple[float, str, float] | None = None    # (clearance m, zone, its margin m) at the least spare
        self.violations: list[str] = []
        self.swing_rad = 0.0             # this tick's swing magnitude
        self.label = ""                  # what runs now, for a violation's report
        rig.on_tick.append(self._tick)

    def _tick(self, _record: dict[str, Any]) -> None:
        model = self.rig.drive.model
        states = model.axis_states()
        angles = [s[2] for s in states]
        point = load_point([s[0] for s in states], model.rope_length, angles, self.height)
        self.swing_rad = math.hypot(*angles)
        for zone in self.rig.gw.zones.all():
            distance = clearance(zone, point)
            spare = distance - zone.margin_m
            if spare < self.smallest_spare_m:
                self.smallest_spare_m, self.closest = spare, (distance, zone.name, zone.margin_m)
            if spare < 0.0:
                self.violations.append(f"{self.label}: t = {self.rig.t:.3f} s, the load at ({point[0]:.3f}, "
                                       f"{point[1]:.3f}, {point[2]:.3f}) m is {-spare:.4f} m inside the margin of "
                                       f"zone {zone.name}")


def enabled_rig(cfg: Config) -> CoreRig:
    rig = CoreRig(cfg)
    rig.run(0.05)
    reply = rig.request("enable")
    if not reply["ok"]:
        raise RuntimeError(f"enable refused: {reply}")
    return rig


# the gateway's refusal of a leg over zones while the plan still moves (the settle rule may end a move first)
NOT_AT_REST = "starts from rest"


def run_leg(rig: CoreRig, target: dict[str, float], spare_s: float = 30.0) -> dict[str, Any]:
    """Move to `target` (the `move` request's shape) and run until the leg is done (its phases issued and the
    settle rule satisfied); the reply. A leg over zones refused because the plan's tail still moves is asked
    again every tick until the plan is at rest. RuntimeError when the leg does not end within its planned time
    plus `spare_s`."""
    reply = rig.request("move", target)
    for _ in range(round(spare_s / rig.period)):
        if reply["ok"] or NOT_AT_REST not in reply["error"]:
            break
        rig.step()
        reply = rig.request("move", target)
    if not reply["ok"]:
        return reply
    budget = reply.get("leg", {}).get("duration_s", 60.0) + spare_s
    if not rig.run_until(lambda: rig.gw.leg_done(rig.t) or rig.gw.state is GatewayState.FAULT, budget) \
            or rig.gw.state is not GatewayState.HOLDING:
        raise RuntimeError(f"the leg to {target} did not end at rest within {budget:.0f} s: {rig.gw.state.value}, "
                           f"{rig.gw.fault}")
    return reply


@dataclass
class RandomCycles:
    """What seeded random cycles gave: legs planned and refused, the ticks within a margin, the least spare."""

    cycles: int = 0
    planned: int = 0
    refused: int = 0
    violations: list[str] = field(default_factory=list)
    unnamed: list[str] = field(default_factory=list)     # refusals naming neither a zone nor a limit
    refusals: list[str] = field(default_factory=list)
    smallest_spare_m: float = math.inf

    def add(self, other: RandomCycles) -> None:
        self.cycles += other.cycles
        self.planned += other.planned
        self.refused += other.refused
        self.violations += other.violations
        self.unnamed += other.unnamed
        self.refusals += other.refusals
        self.smallest_spare_m = min(self.smallest_spare_m, other.smallest_spare_m)


def random_zones(rng: random.Random, cfg: Config) -> list[dict[str, Any]]:
    """One to three boxes over the trolley's travel (on two axes over part of the bridge's too), some too high
    to pass over, none holding the start (the axes at 0, the rope at crane.rope_length_m) within its margin."""
    low, high = cfg.limits.travel_min_m, cfg.limits.travel_max_m
    span = high - low
    height = cfg.crane.suspension_height_m
    shortest = cfg.hoist.rope_length_min_m
    two = len(axis_names(cfg)) > 1
    start = load_point((0.0,) * len(axis_names(cfg)), cfg.crane.rope_length_m, (), height)
    while True:
        zones = []
        for i in range(rng.randint(1, 3)):
            left = rng.uniform(low + 0.05 * span, high - 0.1 * span)
            zone = {"name": f"z{i}", "x_m": [round(left, 3), round(left + rng.uniform(0.015, 0.15) * span, 3)],
                    "top_m": round(rng.uniform(0.1, 1.05) * (height - shortest), 3),
                    "margin_m": round(rng.uniform(0.01, 0.04) * span, 3)}
            if two:
                bridge = axis_limits(cfg, "bridge")
                y0 = rng.uniform(bridge.travel_min_m, bridge.travel_max_m)
                zone["y_m"] = [round(y0, 3), round(y0 + rng.uniform(0.1, 0.5) * (bridge.travel_max_m - y0), 3)]
            zones.append(zone)
        room = 0.05 * span
        if all(start[0] < z["x_m"][0] - z["margin_m"] - room or start[2] > z["top_m"] + z["margin_m"] + room
               for z in zones):
            return zones


def random_target(rng: random.Random, cfg: Config, zones: list[dict[str, Any]]) -> dict[str, float]:
    """A `move` target: the trolley anywhere on its travel, or (every other one) just outside a zone's side,
    where the load is closest to the zone as the trolley stops or starts; the bridge anywhere; the rope anywhere
    in the hoist's range."""
    low, high = cfg.limits.travel_min_m, cfg.limits.travel_max_m
    if rng.random() < 0.5:
        x = rng.uniform(low, high)
    else:
        zone = rng.choice(zones)
        gap = zone["margin_m"] + rng.uniform(0.0, 0.05) * (high - low)
        x = zone["x_m"][0] - gap if rng.random() < 0.5 else zone["x_m"][1] + gap
    # not on a soft limit itself: the trolley settling there may pass it by an encoder count, which faults
    inset = 0.01 * (high - low)
    target = {"trolley": round(min(high - inset, max(low + inset, x)), 3)}
    if len(axis_names(cfg)) > 1:
        bridge = axis_limits(cfg, "bridge")
        inset = 0.01 * (bridge.travel_max_m - bridge.travel_min_m)
        target["bridge"] = round(rng.uniform(bridge.travel_min_m + inset, bridge.travel_max_m - inset), 3)
    target["hoist"] = round(rng.uniform(cfg.hoist.rope_length_min_m, cfg.hoist.rope_length_max_m), 3)
    return target


def random_cycles(cfg: Config, cycles: range, seed: int, entries: int = 2) -> RandomCycles:
    """The cycles numbered `cycles` (each seeded by (seed, its number), so any share of them runs alone and
    alike): random zones in the config, `entries` random targets each, every leg planned and run or refused."""
    out = RandomCycles()
    for number in cycles:
        rng = random.Random(f"{seed}/{number}")
        zones = random_zones(rng, cfg)
        rig = enabled_rig(with_overrides(cfg, zones=zones))
        watch = LoadWatch(rig)
        out.cycles += 1
        for entry in range(entries):
            target = random_target(rng, cfg, zones)
            watch.label = f"cycle {number} entry {entry} {target} over {zones}"
            reply = run_leg(rig, target)
            if reply["ok"]:
                out.planned += 1
                continue
            out.refused += 1
            why = reply["error"]
            out.refusals.append(why)
            if not (reply.get("zone") and reply["zone"] in why) and "limit" not in why:
                out.unnamed.append(f"{watch.label}: {why}")
        out.violations += watch.violations
        out.smallest_spare_m = min(out.smallest_spare_m, watch.smallest_spare_m)
    return out
