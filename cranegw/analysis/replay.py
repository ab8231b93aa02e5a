"""`cranegw replay`: analyse, re-send and re-run MCAP logs of the daemon.

A rotated set (or a log directory) reads as one run. The analysis is plain code over the decoded
messages; re-sending (`--play`) is a thin loop around the frames. Re-running (`--rerun`) feeds a fresh
`Gateway` the logged inputs (received frames, operator commands, bus failures, ticks) at their times and
in their order, and compares every command it sends with the logged one.

A damaged log is read chunk by intact chunk (`cranegw.log.integrity`), and every result says what was
lost (`loss_report`). A rerun compares up to the first lost chunk only: the gateway's state after a gap
depends on the frames and commands in it, so no command after it can be reproduced.
"""

from __future__ import annotations

import bisect
import csv
import json
import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from cranegw.config import Config, config_from_mapping, field_name
from cranegw.core.metrics import MoveMetrics, PlanarMetrics, SettleRule, move_metrics, planar_metrics
from cranegw.core.tickstats import percentiles
from cranegw.gateway import Gateway
from cranegw.log.canframes import (
    FRAME_MARK,
    FRAMES_TOPIC,
    can_message,
    frame_payload,
    frame_stamp_ns,
    frames_of,
    logged_frames,
)
from cranegw.log.daemonlog import EVENT_TOPIC, LOG_TOPIC, TICK_TOPIC
from cranegw.log.encoding import decode_message
from cranegw.log.integrity import Damage, LogHealth
from cranegw.log.metadata import config_from_metadata
from cranegw.log.reader import log_files, read_in_sequence, read_messages, read_metadata, read_raw_messages
from cranegw.log.scene import SCENE_TOPIC

MIN_MOVE_TICKS = 10


@dataclass
class Run:
    """One logged run: tick records, events and frame count, in log-time order."""

    ticks: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    frames: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    health: LogHealth = field(default_factory=LogHealth)   # what reading found damaged or missing
    windowed: bool = False                                  # read with --start/--end
    start_ns: int | None = None       # log time of the log's first message: the base of --start/--end
    start_time_s: float = 0.0         # the daemon's clock then (its monotonic clock: anywhere in real time)

    def since_start_s(self, time_s: float) -> float:
        """A time of the daemon's clock as seconds after the log's start, to the tick resolution (1 µs)."""
        return round(time_s - self.start_time_s, 6)


def load_run(paths: Iterable[str], start_s: float | None = None, end_s: float | None = None) -> Run:
    """Read ticks, events and the frame count; `start_s`/`end_s` are seconds from the start of the log."""
    files = log_files(list(paths))
    if not files:
        raise ValueError("no MCAP files found")
    start_ns = end_ns = None
    first = next(iter(read_messages(files)), None)
    first_timed = next(iter(read_messages(files, (TICK_TOPIC, EVENT_TOPIC))), None)
    if start_s is not None or end_s is not None:
        if first is None:
            raise ValueError("the log holds no messages")
        base = first[1]
        start_ns = None if start_s is None else base + round(start_s * 1e9)
        end_ns = None if end_s is None else base + round(end_s * 1e9)
    run = Run(windowed=start_ns is not None or end_ns is not None, start_ns=None if first is None else first[1],
              start_time_s=0.0 if first_timed is None else first_timed[2]["time_s"])
    # frames are counted, not decoded: they are most of the bytes
    counts = {FRAMES_TOPIC: 0}
    for topic, log_time, data in read_raw_messages(files, start_ns=start_ns, end_ns=end_ns, counts=counts,
                                                   count_marker=FRAME_MARK, health=run.health):
        if run.first_ns is None:
            run.first_ns = log_time
        run.last_ns = log_time
        if topic == TICK_TOPIC:
            run.ticks.append(decode_message(data))
        elif topic == EVENT_TOPIC:
            run.events.append(decode_message(data))
    run.frames = counts[FRAMES_TOPIC]
    # log time is the wall clock, which may step back; the tick index does not (and `move_records` bisects)
    run.ticks.sort(key=lambda record: record["tick"])
    return run


def find_moves(run: Run, axes: Sequence[str] = ("trolley",)
               ) -> list[tuple[float, float | None, tuple[float, ...], list[float] | None]]:
    """(start time, end time or None, targets, rope targets or None) of each move: from a retarget to the next
    one. A retarget is one target event per axis at the same time (a log of a one-axis crane, or older, names no
    axis), and one of the hoist (axis `hoist`) when the move names rope lengths. A leg over zones (a `path` event
    with its `leg`) is one move from its start: the target events of its later phases (a `path` event with the
    `phase` at the same time) carry on the move, the rope's adding its length to the move's rope targets. A leg
    cancelled before its travel was issued moved no axis and is no move."""
    phases = {e["time_s"] for e in run.events
              if e["kind"] == "path" and e["data"].get("phase") not in (None, "cancelled")}
    starts: list[tuple[float, dict[str, Any]]] = []
    for e in run.events:
        t = e["time_s"]
        if e["kind"] == "path" and "leg" in e["data"]:
            if not starts or starts[-1][0] != t:
                starts.append((t, {}))
            continue
        if e["kind"] != "target":
            continue
        axis = e["data"].get("axis", axes[0])
        if not starts or (starts[-1][0] != t and t not in phases):
            starts.append((t, {}))
        targets = starts[-1][1]
        if axis == "hoist" and "hoist" in targets and starts[-1][0] != t:
            targets["hoist"] = [*targets["hoist"], *e["data"]["new"]]
        else:
            targets[axis] = e["data"]["new"]
    moves = []
    for i, (t, targets) in enumerate(starts):
        if any(axis not in targets for axis in axes):
            continue
        end = starts[i + 1][0] if i + 1 < len(starts) else None
        moves.append((t, end, tuple(targets[axis] for axis in axes), targets.get("hoist")))
    return moves


def move_records(run: Run, start: float, end: float | None) -> list[dict[str, Any]]:
    """The ticks with start ≤ time_s < end (ticks are in time order: an hour has 720 000 and 360 moves)."""
    first = bisect.bisect_left(run.ticks, start, key=_tick_time)
    last = len(run.ticks) if end is None else bisect.bisect_left(run.ticks, end, lo=first, key=_tick_time)
    return run.ticks[first:last]


def _tick_time(record: dict[str, Any]) -> float:
    return record["time_s"]


def record_metrics(records: list[dict[str, Any]], axes: Sequence[str], targets: Sequence[float],
                   settle: SettleRule) -> MoveMetrics | PlanarMetrics:
    """The Table-I indices of a move from the gateway's tick records (times from the first record)."""
    t0 = records[0]["time_s"]
    time_s = [r["time_s"] - t0 for r in records]
    series = [tuple([r[field_name(axis, key)] for r in records]
                    for key in ("trolley_position_m", "swing_angle_rad", "force_n")) for axis in axes]
    rope = [r["rope_length_m"] for r in records] if "rope_length_m" in records[0] else None
    if len(axes) == 1:
        (x, th, f), = series
        return move_metrics(time_s, x, th, f, targets[0], settle, rope)
    return planar_metrics(time_s, axes, series, targets, settle, rope)


def analyse(run: Run, settle: SettleRule, axes: Sequence[str] = ("trolley",)) -> dict[str, Any]:
    """The replay summary (the `--json` object) of a crane of these axes; the settling indices by `settle`."""
    lateness = [r["lateness_s"] for r in run.ticks if r.get("lateness_s") is not None]
    moves = []
    for start, end, targets, rope_targets in find_moves(run, axes):
        recs = move_records(run, start, end)
        if len(recs) < MIN_MOVE_TICKS:
            continue
        m = record_metrics(recs, axes, targets, settle)
        hoist = {"hoist_m": rope_targets} if rope_targets is not None else {}
        # ticks lost in a damaged log: the indices integrate and look for the settling over the gap
        lost = recs[-1]["tick"] - recs[0]["tick"] + 1 - len(recs)
        moves.append({"start_s": run.since_start_s(start),
                      "target_m": _metres(targets[0]) if len(axes) == 1 else [_metres(x) for x in targets], **hoist,
                      "ticks": len(recs), **({"ticks_lost": lost} if lost else {}), **m.as_dict()})
    # the run's own clock (in lockstep it runs faster than the wall clock of the log times)
    duration = run.ticks[-1]["time_s"] - run.ticks[0]["time_s"] if len(run.ticks) > 1 else 0.0
    return {
        "duration_s": round(duration, 6),
        "ticks": len(run.ticks),
        "frames": run.frames,
        "faults": [{"time_s": run.since_start_s(e["time_s"]), "reason": e["message"]} for e in run.events
                   if e["kind"] == "fault" and "cleared" not in e["data"]],   # not the resets that clear one
        "target_changes": [{"time_s": run.since_start_s(e["time_s"]), "old": _metres(e["data"].get("old")),
                            "new": _metres(e["data"].get("new"))} for e in run.events if e["kind"] == "target"],
        "tick_lateness_ms": {k: _ms(v) for k, v in percentiles(lateness).items()},
        "missed_ticks": run.ticks[-1].get("missed_ticks", 0) if run.ticks else 0,
        "moves": moves,
    }


def _metres(value: Any) -> Any:
    """A target as reported: to 1 nm (the float noise of the planner's sums left out)."""
    return round(value, 9) if isinstance(value, float) else value


def _ms(value: float) -> float | None:
    return None if math.isnan(value) else value * 1e3


def config_of(paths: Iterable[str]) -> Config:
    """The config the logged run used, from the metadata of its first file (of the next, if that one's is
    damaged: every file of a run carries it)."""
    files = log_files(list(paths))
    problem = None
    for path in files:
        try:
            mapping = config_from_metadata(read_metadata(path))
        except (KeyError, ValueError) as exc:
            problem = problem or exc
            continue
        return config_from_mapping(mapping, f"{path} (metadata)")
    raise ValueError(f"{files[0]}: not a cranegw log (no readable cranegw.config metadata: {problem})")


def select_run(files: list[Path]) -> tuple[list[Path], str | None]:
    """The files of one run: a log directory collects many runs (each demo adds one). Files of the same
    run share their `run_start_ns`; the latest run is taken, and a note says so when there were more. A
    damaged file whose run metadata is unreadable goes with the file written before it (after it, if first)."""
    runs: dict[str, list[Path]] = {}
    starts: list[str | None] = []
    notes = []
    for path in files:
        health = LogHealth()
        try:
            start = read_metadata(path, health)["cranegw.log"]["run_start_ns"]
        except (KeyError, ValueError, OSError) as exc:
            if not health.damaged:
                raise ValueError(f"{path}: not a readable cranegw log ({exc})") from None
            start = None
            notes.append(f"{path.name}: its run metadata is damaged; taken as part of the run of the file "
                         "written next to it")
        starts.append(start)
    known = [start for start in starts if start is not None]
    if not known:
        return files, "; ".join(notes)
    for index, path in enumerate(files):
        start = starts[index] or next((s for s in reversed(starts[:index]) if s is not None), None) or known[0]
        runs.setdefault(start, []).append(path)
    latest = max(runs, key=int)
    if len(runs) > 1:
        notes.append(f"{len(runs)} runs in these files; replaying the latest ({len(runs[latest])} file(s) from "
                     f"{runs[latest][0].name}); name a run's files to replay another")
    return runs[latest], "; ".join(notes) or None


def loss_report(run: Run) -> dict[str, Any]:
    """What reading the log found lost or damaged (`complete`: nothing), and the ticks read against the
    number the files' summaries count (None where a file has no intact summary, or under --start/--end)."""
    health = run.health
    logged = None if run.windowed else health.expected(TICK_TOPIC)
    return {"complete": not health.damaged, "ticks_read": len(run.ticks), "ticks_logged": logged,
            "windowed": run.windowed, **health.as_dict()}


def loss_lines(run: Run) -> list[str]:
    """The loss report in words: one line for the count, one for each file without its summary, one a damage."""
    report = loss_report(run)
    if report["complete"]:
        return []
    logged = report["ticks_logged"]
    count = (f" of {logged} the files' summaries count ({logged - report['ticks_read']} lost)" if logged is not None
             else " (how many the log held is unknown: " + ("read with --start/--end)" if report["windowed"] else
                                                             "a file has no intact summary)"))
    return [f"DAMAGED LOG: {report['ticks_read']} ticks read{count}", *health_lines(run.health, run.start_ns)]


def health_lines(health: LogHealth, base_ns: int | None = None) -> list[str]:
    """A line for each file without an intact summary and for each damage; times from `base_ns` (default: the
    earliest time a damage names)."""
    if base_ns is None:
        base_ns = min((d.start_ns for d in health.damage if d.start_ns is not None), default=0)
    lines = []
    for file in health.files.values():
        if file.summary != "intact":
            lines.append(f"  {Path(file.file).name}: summary {file.summary}"
                         + (" (the file is cut short)" if file.summary == "missing" else ""))
        lines += [f"  {_damage_line(damage, base_ns)}" for damage in file.damage]
    return lines


def rerun_gap_lines(result: RerunResult, loss: dict[str, Any]) -> list[str]:
    """What a rerun of a damaged log did not compare."""
    if result.gap is None:
        return []
    gap = result.gap
    logged = loss["ticks_logged"]
    lost = f"{logged - loss['ticks_read']} ticks lost in the damage" if logged is not None else \
        "the ticks lost in the damage (how many is unknown: a file has no intact summary)"
    return [f"NOT COMPARED: everything from the first lost chunk on ({gap.file} byte {gap.offset}): "
            f"{result.ticks_after_gap} ticks read after it and {lost}, with the commands among them; the gateway's "
            "state after lost frames and commands cannot be reproduced, so no command after a gap can be compared"]


def _damage_line(damage: Damage, base_ns: int | None) -> str:
    def at(ns: int | None) -> str:
        return "?" if ns is None else f"{(ns - (base_ns or 0)) / 1e9:.3f} s"

    until = "the end" if damage.end_ns is None else at(damage.end_ns)
    span = f", messages lost from {at(damage.start_ns)} to {until}" if damage.lost else ", no message lost"
    resumed = "" if damage.resumed_at is None else f", read on from byte {damage.resumed_at}"
    return f"{damage.file} byte {damage.offset}: {damage.what}{span}{resumed}"


@dataclass
class RerunResult:
    ticks: int = 0                 # ticks re-run, each compared: its force and its frames
    differing: int = 0             # ticks whose force or frames differ from the log
    worst_force_n: float = 0.0     # the largest |ΔF| of those
    first_difference: str | None = None
    gap: Damage | None = None      # the first lost chunk: nothing from it on was compared
    ticks_after_gap: int = 0       # ticks read after it, not compared


class RerunError(ValueError):
    """The log cannot be re-run exactly (written before the rerunnable format, or messages were lost)."""


def require_numbered(files: list[Path]) -> None:
    """Raise `RerunError` unless the log numbers its messages (the daemon's order, which a rerun needs): checked
    before the logged config is read, since an old log's config may name files of the install that wrote it."""
    if next(read_in_sequence(files), None) is None:
        raise RerunError("no numbered messages: this log was written before cranegw logged its inputs in order "
                         "(the analysis works; a rerun needs a log of this version)")


def rerun(files: list[Path], cfg: Config) -> RerunResult:
    """Feed the logged inputs through a fresh `Gateway` on `cfg` and compare what it sends with the log, up
    to the first lost chunk of a damaged log (`gap`; the ticks read after it are counted, not compared)."""
    require_numbered(files)
    gw = Gateway(cfg)
    result = RerunResult()
    sent: list[tuple[int, bytes]] = []      # this tick's logged frames, as sent
    confirm_sent = False                    # the last tick's first frame went out (no send failure logged)
    expected: int | None = None
    missed = 0
    start_time_s: float | None = None       # the daemon's clock at the log's first event or tick
    health = LogHealth()
    for sequence, publish_ns, topic, data in read_in_sequence(files, (TICK_TOPIC, EVENT_TOPIC, LOG_TOPIC,
                                                                      FRAMES_TOPIC, SCENE_TOPIC), health):
        if result.gap is None and any(file.damage for file in health.files.values()):
            result.gap = next((damage for damage in health.damage if damage.lost), None)
        if result.gap is not None:
            result.ticks_after_gap += topic == TICK_TOPIC
            continue
        if expected is not None and sequence != expected:
            raise RerunError(f"messages {expected} … {sequence - 1} are missing from the log (the writer "
                             "dropped them, or the file is a `--recover` copy of a damaged one): a rerun cannot be "
                             "exact")
        expected = sequence + 1
        if topic in (LOG_TOPIC, SCENE_TOPIC):
            continue  # the events again, as log lines; the scene, drawn from the ticks
        message = decode_message(data)
        if topic == FRAMES_TOPIC:
            for at_ns, frame in frames_of(message, publish_ns):
                if frame["direction"] == "tx":
                    sent.append((frame["id"], frame_payload(frame)))
                    continue
                if confirm_sent:
                    gw.on_sent()
                    confirm_sent = False
                gw.on_frame(at_ns / 1e9, frame["id"], frame_payload(frame), frame["is_extended"],
                            frame["is_error"], frame["is_rtr"])
            gw.drain_events()
            continue
        if start_time_s is None:
            start_time_s = message["time_s"]
        if topic == EVENT_TOPIC and message["kind"] == "bus" and message["data"]["failure"] == "send":
            if message["data"]["frame_index"] > 0 and confirm_sent:
                gw.on_sent()
            confirm_sent = False
            gw.on_send_failure(message["time_s"], message["data"]["reason"], message["data"]["frame_index"])
            continue
        if confirm_sent:
            gw.on_sent()
            confirm_sent = False
        if topic == EVENT_TOPIC:
            if message["kind"] == "command":
                gw.request(message["time_s"], message["data"]["command"], message["data"]["target"])
            elif message["kind"] == "bus":
                gw.on_bus_failure(message["time_s"], message["data"]["reason"])
        else:
            frames, record = gw.tick(message["time_s"], message["missed_ticks"] - missed)
            missed = message["missed_ticks"]
            _compare(result, message, record, [(f.arbitration_id, f.data) for f in frames][:len(sent)], sent,
                     message["time_s"] - start_time_s)
            sent = []
            confirm_sent = True
        gw.drain_events()
    return result


def _compare(result: RerunResult, logged: dict[str, Any], record: dict[str, Any], frames: list[tuple[int, bytes]],
             sent: list[tuple[int, bytes]], since_start_s: float) -> None:
    result.ticks += 1
    force_differs = record["force_n"] != logged["force_n"]
    if not force_differs and frames == sent:
        return
    result.differing += 1
    if force_differs:
        result.worst_force_n = max(result.worst_force_n, abs(record["force_n"] - logged["force_n"]))
    if result.first_difference is None:
        at = f"tick {logged['tick']} at {since_start_s:.6f} s"
        result.first_difference = (f"{at}: force {record['force_n']!r} N, logged {logged['force_n']!r} N"
                                   if force_differs else f"{at}: frames differ")


def play(paths: Iterable[str], bus: can.BusABC, speed: float = 1.0, loop: bool = False,
         start_s: float | None = None, end_s: float | None = None, health: LogHealth | None = None) -> int:
    """Re-send the logged frames with their original timing (like canplayer); returns frames sent. Damaged
    chunks are skipped (reported into `health`)."""
    if not speed > 0:
        raise ValueError(f"--speed must be positive, got {speed}")
    files = log_files(list(paths))
    sent = 0
    while True:
        t_log0 = t_wall0 = None
        for frame in logged_frames(files, health=health):
            log_time = frame_stamp_ns(frame)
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
    columns = list(dict.fromkeys(key for record in run.ticks for key in record))  # a value may come later
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, columns, extrasaction="ignore")
        w.writeheader()
        w.writerows(run.ticks)


def plot(run: Run, path: str, axes: Sequence[str], rope_length_m: float) -> None:
    from cranegw.analysis.plotting import plot_demo

    if not run.ticks:
        raise ValueError("the log holds no ticks")
    plot_demo(path, run.ticks, axes, rope_length_m, f"cranegw replay: {len(run.ticks)} ticks",
              extra=[("lateness [ms]", [("tick lateness", [r["lateness_s"] * 1e3 for r in run.ticks])])])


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
        target = m["target_m"] if isinstance(m["target_m"], list) else [m["target_m"]]
        lost = f" (over {m['ticks_lost']} lost ticks: not to be trusted)" if m.get("ticks_lost") else ""
        print(f"move {i} to {', '.join(f'{x:g}' for x in target)} m{lost}: " + ", ".join(
            f"{k} {'— (never settled)' if m[k] is None else f'{m[k]:.4g}'}"
            for k in ("final_error_m", "theta_max_deg", "ts_s", "force_max_n", "force_sq_integral_n2s",
                      "residual_swing_deg")))


def summary_json(summary: dict[str, Any]) -> str:
    return json.dumps(summary)
