"""`cranegw replay`: analyse, re-send and re-run MCAP logs of the daemon.

A rotated set (or a log directory) reads as one run. The analysis is plain code over the decoded
messages; re-sending (`--play`) and re-running (`--rerun`) are thin loops around it.
"""

from __future__ import annotations

import bisect
import csv
import json
import math
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from cranegw.config import Config, config_from_mapping
from cranegw.control import ControlLaw
from cranegw.logschema import EVENT_TOPIC, TICK_TOPIC
from cranegw.mcaplog import (
    FRAMES_TOPIC,
    can_message,
    config_from_metadata,
    decode_message,
    log_files,
    read_messages,
    read_metadata,
    read_raw_messages,
)
from cranegw.metrics import move_metrics
from cranegw.tickstats import percentiles

MIN_MOVE_TICKS = 10


@dataclass
class Run:
    """One logged run: tick records, events and frame count, in log-time order."""

    ticks: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    frames: int = 0
    last_ns: int | None = None


def load_run(paths: Iterable[str], start_s: float | None = None, end_s: float | None = None) -> Run:
    """Read ticks, events and the frame count; `start_s`/`end_s` are seconds from the start of the log."""
    files = log_files(list(paths))
    if not files:
        raise ValueError("no MCAP files found")
    start_ns = end_ns = None
    if start_s is not None or end_s is not None:
        first = next(iter(read_messages(files)), None)
        if first is None:
            raise ValueError("the log holds no messages")
        base = first[1]
        start_ns = None if start_s is None else base + round(start_s * 1e9)
        end_ns = None if end_s is None else base + round(end_s * 1e9)
    run = Run()
    # frames are counted, not decoded: they are four fifths of the messages
    counts = {FRAMES_TOPIC: 0}
    for topic, log_time, data in read_raw_messages(files, start_ns=start_ns, end_ns=end_ns, counts=counts):
        run.last_ns = log_time
        if topic == TICK_TOPIC:
            run.ticks.append(decode_message(data))
        elif topic == EVENT_TOPIC:
            run.events.append(decode_message(data))
    run.frames = counts[FRAMES_TOPIC]
    # log time is the wall clock, which may step back; the tick index does not (and `move_records` bisects)
    run.ticks.sort(key=lambda record: record["tick"])
    return run


def find_moves(run: Run) -> list[tuple[float, float | None, float]]:
    """(start time, end time or None, target) of each move: from a target event to the next one."""
    targets = [(e["time_s"], e["data"]["new"]) for e in run.events if e["kind"] == "target"]
    moves = []
    for i, (t, target) in enumerate(targets):
        end = targets[i + 1][0] if i + 1 < len(targets) else None
        moves.append((t, end, target))
    return moves


def move_records(run: Run, start: float, end: float | None) -> list[dict[str, Any]]:
    """The ticks with start ≤ time_s < end (ticks are in time order: an hour has 720 000 and 360 moves)."""
    first = bisect.bisect_left(run.ticks, start, key=_tick_time)
    last = len(run.ticks) if end is None else bisect.bisect_left(run.ticks, end, lo=first, key=_tick_time)
    return run.ticks[first:last]


def _tick_time(record: dict[str, Any]) -> float:
    return record["time_s"]


def analyse(run: Run, settle_tolerance_m: float = 0.001) -> dict[str, Any]:
    """The replay summary (the `--json` object)."""
    lateness = [r["lateness_s"] for r in run.ticks if r.get("lateness_s") is not None]
    moves = []
    for start, end, target in find_moves(run):
        recs = move_records(run, start, end)
        if len(recs) < MIN_MOVE_TICKS:
            continue
        t0 = recs[0]["time_s"]
        m = move_metrics([r["time_s"] - t0 for r in recs], [r["trolley_position_m"] for r in recs],
                         [r["swing_angle_rad"] for r in recs], [r["force_n"] for r in recs], target,
                         settle_tolerance_m)
        moves.append({"start_s": start, "target_m": target, "ticks": len(recs), **m.as_dict()})
    # the run's own clock (in lockstep it runs faster than the wall clock of the log times)
    duration = run.ticks[-1]["time_s"] - run.ticks[0]["time_s"] if len(run.ticks) > 1 else 0.0
    return {
        "duration_s": duration,
        "ticks": len(run.ticks),
        "frames": run.frames,
        "faults": [{"time_s": e["time_s"], "reason": e["message"]} for e in run.events
                   if e["kind"] == "fault" and "cleared" not in e["data"]],   # not the resets that clear one
        "target_changes": [{"time_s": e["time_s"], "old": e["data"].get("old"), "new": e["data"].get("new")}
                           for e in run.events if e["kind"] == "target"],
        "tick_lateness_ms": {k: _ms(v) for k, v in percentiles(lateness).items()},
        "missed_ticks": run.ticks[-1].get("missed_ticks", 0) if run.ticks else 0,
        "moves": moves,
    }


def _ms(value: float) -> float | None:
    return None if math.isnan(value) else value * 1e3


def config_of(paths: Iterable[str]) -> Config:
    """The config the logged run used, from the metadata of its first file."""
    files = log_files(list(paths))
    try:
        mapping = config_from_metadata(read_metadata(files[0]))
    except (KeyError, ValueError) as exc:
        raise ValueError(f"{files[0]}: not a cranegw log (no readable cranegw.config metadata: {exc})") from None
    return config_from_mapping(mapping, f"{files[0]} (metadata)")


def select_run(files: list[Path]) -> tuple[list[Path], str | None]:
    """The files of one run: a log directory collects many runs (each demo adds one). Files of the same
    run share their `run_start_ns`; the latest run is taken, and a note says so when there were more."""
    runs: dict[str, list[Path]] = {}
    for path in files:
        try:
            start = read_metadata(path)["cranegw.log"]["run_start_ns"]
        except (KeyError, ValueError, OSError) as exc:
            raise ValueError(f"{path}: not a readable cranegw log ({exc})") from None
        runs.setdefault(start, []).append(path)
    latest = max(runs, key=int)
    note = None
    if len(runs) > 1:
        note = (f"{len(runs)} runs in these files; replaying the latest ({len(runs[latest])} file(s) from "
                f"{runs[latest][0].name}); name a run's files to replay another")
    return runs[latest], note


def rerun(run: Run, cfg: Config) -> tuple[int, float, int]:
    """Feed the logged inputs through the current control law: (commands compared, largest |ΔF| in N,
    commands that differ). Restarts, targets and ticks are replayed in the order the gateway did them."""
    law = ControlLaw(cfg)
    events = sorted((e for e in run.events if e["kind"] in ("state", "target")), key=lambda e: e["time_s"])
    i = 0
    compared = differing = 0
    worst = 0.0
    for rec in run.ticks:
        t = rec["time_s"]
        while i < len(events) and events[i]["time_s"] <= t:
            e = events[i]
            if e["kind"] == "state" and "reset_time_s" in e["data"]:
                d = e["data"]
                law.reset(d["reset_time_s"], d["reset_position_m"], d["reset_swing_rad"])
            elif e["kind"] == "target" and e["data"].get("new") is not None:
                law.retarget(e["data"]["new"])
            i += 1
        if rec["enable"]:
            force = law.tick(t, rec["trolley_position_m"], rec["swing_angle_rad"],
                             rec["swing_rate_measured_rad_s"]).force
            compared += 1
            if force != rec["force_n"]:
                differing += 1
                worst = max(worst, abs(force - rec["force_n"]))
        else:
            law.reset(t, rec["trolley_position_m"], rec["swing_angle_rad"])
    return compared, worst, differing


def play(paths: Iterable[str], bus: can.BusABC, speed: float = 1.0, loop: bool = False,
         start_s: float | None = None, end_s: float | None = None) -> int:
    """Re-send the logged frames with their original timing (like canplayer); returns frames sent."""
    if not speed > 0:
        raise ValueError(f"--speed must be positive, got {speed}")
    files = log_files(list(paths))
    sent = 0
    while True:
        t_log0 = t_wall0 = None
        for _, log_time, frame in read_messages(files, topics=[FRAMES_TOPIC]):
            if t_log0 is None:
                t_log0, t_wall0 = log_time, time.perf_counter()
            offset = (log_time - t_log0) / 1e9
            if start_s is not None and offset < start_s:
                continue
            if end_s is not None and offset > end_s:
                break
            delay = t_wall0 + offset / speed - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            bus.send(can_message(frame))
            sent += 1
        if not loop:
            return sent


def write_csv(run: Run, path: str) -> None:
    if not run.ticks:
        raise ValueError("the log holds no ticks")
    columns = list(run.ticks[0])
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, columns, extrasaction="ignore")
        w.writeheader()
        w.writerows(run.ticks)


def plot(run: Run, path: str) -> None:
    from cranegw.plotting import plot_run

    if not run.ticks:
        raise ValueError("the log holds no ticks")
    t0 = run.ticks[0]["time_s"]
    col = {k: [r[k] for r in run.ticks] for k in ("trolley_position_m", "planned_position_m", "swing_angle_rad",
                                                 "force_n", "lateness_s")}
    plot_run(path, [r["time_s"] - t0 for r in run.ticks], [
        ("x [m]", [("encoder", col["trolley_position_m"]), ("planned xc", col["planned_position_m"])]),
        ("θ [deg]", [("swing sensor", [math.degrees(v) for v in col["swing_angle_rad"]])]),
        ("Fa [N]", [("force command", col["force_n"])]),
        ("lateness [ms]", [("tick lateness", [v * 1e3 for v in col["lateness_s"]])]),
    ], f"cranegw replay: {len(run.ticks)} ticks")


def print_summary(summary: dict[str, Any], files: list[Path]) -> None:
    lat = summary["tick_lateness_ms"]
    print(f"{len(files)} file(s), {summary['duration_s']:.1f} s, {summary['ticks']} ticks, "
          f"{summary['frames']} frames, {len(summary['faults'])} fault(s), "
          f"{len(summary['target_changes'])} target change(s)")
    if lat["p50"] is not None:
        print(f"tick lateness: p50 {lat['p50']:.3f} ms, p99 {lat['p99']:.3f} ms, max {lat['max']:.3f} ms")
    for f in summary["faults"]:
        print(f"fault at {f['time_s']:.3f} s: {f['reason']}")
    for i, m in enumerate(summary["moves"], 1):
        print(f"move {i} to {m['target_m']:g} m: " + ", ".join(
            f"{k} {'—' if m[k] is None else f'{m[k]:.4g}'}"
            for k in ("final_error_m", "theta_max_deg", "ts_s", "force_max_n", "force_sq_integral_n2s",
                      "residual_swing_deg")))


def summary_json(summary: dict[str, Any]) -> str:
    return json.dumps(summary)
