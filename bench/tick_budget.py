"""The tick's budget (issue 25): the gateway's work per 5 ms tick and the lockstep demo's speed, side by side
with an earlier commit in one run.

    .venv/bin/python -m bench.tick_budget --base REV [--rounds 3] [--periods 3000]
    .venv/bin/python -m bench.tick_budget --base-tree DIR ...   (an earlier checkout with its own venv)

Each figure is measured through what both versions share, the two alternating round by round so that both
see the same machine (shared: CPU time is disturbed less by the neighbours than wall time):
- compute: per period of the frame-by-frame rig (`devtools.harness.CoreRig`, `CanopenRig`: the gateway and
  the simulated drive), the CPU time of this thread (`time.thread_time_ns`, so not the log writer's thread)
  for what `GatewayDaemon._drain` and `._tick` do per tick, over a python-can `virtual` bus: the period's
  frames polled off the bus, each to `Gateway.on_frame` and the log's frame hook, the tick, every command
  frame sent (`BusPort.send`) and handed to the log, the tick record handed to the log (`DaemonLog`, thread
  writer) and the events drained. Over a move and its settling (`--periods` ticks);
  p50 and p99 of the ticks, the gateway's own part (`on_frame` + `tick`) beside it. Goal: one axis DBC
  p50 ≤ 50 µs, p99 ≤ 200 µs; CANopen, two axes and the hoist beside it. Beside it, the gateway core alone:
  the rig's run recorded (every `on_frame`, `tick` and request) and fed to a fresh `Gateway` again in a
  tight loop, µs of CPU per tick (the least of 5 passes): the steadiest figure on a shared machine.
- lockstep: crane seconds per wall second of `cranegw demo --json` (15 s, with its MCAP log). Goal: one-axis
  DBC ≥ 30×, CANopen ≥ 20×, two axes with the hoist ≥ 15×.
A figure that misses its goal by more than 20 % prints MISSED, within 20 % "missed by N %", else met (`bench.verdict`).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from bench import command_line, verdict
from bench.versions import prepare

ROOT = Path(__file__).resolve().parents[1]
DEMO_S = 15.0

# (name, rig class, config file or None, move target) for the compute figure
RIGS = (
    ("one axis, DBC", "CoreRig", None, 0.6),
    ("one axis, CANopen", "CanopenRig", None, 0.6),
    ("two axes, DBC", "CoreRig", "config/two-axis.yaml", {"trolley": 0.6, "bridge": 0.4}),
    ("hoist, DBC", "CoreRig", "config/hoist.yaml", {"trolley": 0.6, "hoist": 0.4}),
    ("two axes with the hoist, DBC", "CoreRig", "config/two-axis.yaml+hoist",
     {"trolley": 0.6, "bridge": 0.4, "hoist": 0.5}),
)
COMPUTE_GOAL_US = {"p50": 50.0, "p99": 200.0}       # one axis, DBC

# (name, demo arguments, goal × real time)
DEMOS = (
    ("one axis, DBC", [], 30.0),
    ("one axis, CANopen", ["--protocol", "canopen"], 20.0),
    ("two axes with the hoist, DBC", ["--config", "config/two-axis.yaml", "--hoist", "0.5"], 15.0),
)

_RIG = """
import gc, json, sys, tempfile, time
import can
from cranegw.io.bus import BusPort
from cranegw.log.daemonlog import DaemonLog
import devtools.harness as harness

rig_class, config, target, periods = json.loads(sys.argv[1])
rig = getattr(harness, rig_class)(harness.rig_config(config))
gw, drive, faults = rig.gw, rig.drive, rig.faults
channel = f"tick-budget-{time.time_ns()}"
port = BusPort(can.Bus(interface="virtual", channel=channel, receive_own_messages=False), None)
peer = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
with tempfile.TemporaryDirectory() as tmp:
    log = DaemonLog(rig.cfg, tmp)
    log.attach(rig)
    rig.run_until(lambda: gw.ready() and not gw.protocol.not_ready(), 10.0)
    reply = rig.request("enable")
    assert reply["ok"], reply
    rig.run_until(lambda: gw.state.value == "HOLDING", 5.0)
    reply = rig.request("move", target)
    assert reply["ok"], reply
    canopen = rig_class == "CanopenRig"
    gc.collect()
    gc.freeze()    # as the daemon does once started: start-up garbage is never collected again
    cpu, own = [], []
    clock = time.thread_time_ns
    for _ in range(periods):
        now = rig.t
        if canopen:
            for fault in faults.node_faults(drive.t):
                drive.apply(fault)
        for frame in faults.transform(drive.t, drive.output_frames(drive.t)):
            peer.send(can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=False,
                                  is_error_frame=frame.is_error_frame))
        c0 = clock()
        g = 0
        # what GatewayDaemon._drain and ._tick do
        port.poll()
        while port.rx:
            received_at, msg = port.rx.popleft()
            g0 = clock()
            status = gw.on_frame(now, msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.is_error_frame,
                                 msg.is_remote_frame)
            g += clock() - g0
            for hook in rig.on_frame:
                hook(now, msg, "rx" if status is None else f"rx:{status}")
        g0 = clock()
        out, record = gw.tick(now)
        g += clock() - g0
        for index, frame in enumerate(out):
            handed_to_bus = time.time()
            port.send(frame.arbitration_id, frame.data)
            if index == 0:
                gw.on_sent()
            msg = can.Message(timestamp=handed_to_bus, arbitration_id=frame.arbitration_id, data=frame.data,
                              is_extended_id=frame.is_extended_id, is_rx=False)
            for hook in rig.on_frame:
                hook(now, msg, "tx")
        deadline_ns = round(now * 1e9)
        record.update(deadline_ns=deadline_ns, wake_ns=deadline_ns, lateness_s=0.0, compute_s=0.0)
        for hook in rig.on_tick:
            hook(record)
        rig._flush_events()
        cpu.append(clock() - c0)
        own.append(g)
        received = []
        while (msg := peer.recv(0.0)) is not None:
            received.append(msg)
        stepped = not canopen
        for msg in received:
            if canopen:
                if msg.arbitration_id in drive.command_ids and not faults.accepts_commands(drive.t):
                    continue
                stepped |= drive.on_frame(drive.t, msg.arbitration_id, bytes(msg.data))
            elif faults.accepts_commands(drive.t):
                drive.on_frame(drive.t, msg.arbitration_id, bytes(msg.data))
        if stepped:
            if canopen:
                drive.watchdog(drive.t)
                drive.advance(rig.period)
            else:
                drive.advance(rig.period)
                drive.watchdog(drive.t)
        rig.k += 1
    log.close()
    assert gw.state.value != "FAULT", gw.fault
print(json.dumps({"cpu_us": [v / 1e3 for v in cpu], "own_us": [v / 1e3 for v in own], "state": gw.state.value}))
"""


_CORE = """
import gc, json, sys, time
from cranegw.gateway import Gateway
import devtools.harness as harness

rig_class, config, target, passes = json.loads(sys.argv[1])
rig = getattr(harness, rig_class)(harness.rig_config(config))
gw = rig.gw
calls = []
for name in ("on_frame", "tick", "request"):
    def recorded(*args, _name=name, _f=getattr(gw, name)):
        calls.append((_name, args))
        return _f(*args)
    setattr(gw, name, recorded)
rig.run_until(lambda: gw.ready() and not gw.protocol.not_ready(), 10.0)
rig.request("enable")
rig.run_until(lambda: gw.state.value == "HOLDING", 5.0)
rig.request("move", target)
rig.run(12.0)
ticks = sum(1 for name, _ in calls if name == "tick")
gc.collect()
gc.freeze()
spent = []
for _ in range(passes):
    fresh = Gateway(rig.cfg)
    methods = {name: getattr(fresh, name) for name in ("on_frame", "tick", "request")}
    t0 = time.process_time()
    for name, args in calls:
        methods[name](*args)
    spent.append((time.process_time() - t0) / ticks * 1e6)
    assert fresh.state.value == gw.state.value, (fresh.state, gw.state)
print(json.dumps({"us": min(spent), "ticks": ticks}))
"""


def core_us(tree: Path, rig: tuple, passes: int = 5) -> float:
    """µs of CPU per tick of the gateway core alone (`on_frame` + `tick`), fed a recorded run again: the least
    of `passes` passes."""
    return _rig_script(tree, _CORE, rig, passes, "the core replay")["us"]


def _rig_script(tree: Path, script: str, rig: tuple, count: int, what: str) -> dict:
    """One of the rig scripts run by `tree`'s own Python on `rig` (its class, config and target), its JSON."""
    _, rig_class, config, target = rig
    spec = json.dumps([rig_class, config, target, count])
    out = subprocess.run([str(tree / ".venv/bin/python"), "-c", script, spec], cwd=tree, capture_output=True,
                         text=True, env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"})
    if out.returncode != 0:
        raise RuntimeError(f"{tree}: {what} failed: {out.stderr.strip()[-2000:]}")
    return json.loads(out.stdout)


def _quantile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def compute(tree: Path, rig: tuple, periods: int) -> dict[str, float]:
    """p50 and p99 (µs of CPU) of the whole per-tick work and of the gateway's own part, on `tree`."""
    data = _rig_script(tree, _RIG, rig, periods, "the rig")
    return {"p50": _quantile(data["cpu_us"], 0.5), "p99": _quantile(data["cpu_us"], 0.99),
            "own_p50": _quantile(data["own_us"], 0.5), "own_p99": _quantile(data["own_us"], 0.99)}


def demo_speed(tree: Path, args: list[str], work: Path) -> float:
    """Crane seconds per wall second of `cranegw demo --json` with its log (the demo's own wall time)."""
    log_dir = work / f"demo-{len(list(work.iterdir()))}"
    out = subprocess.run([str(tree / ".venv/bin/cranegw"), "demo", "--json", "--duration", str(DEMO_S), *args,
                          "--log-dir", str(log_dir)], cwd=tree, capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"{tree}: demo {' '.join(args)} failed: {out.stderr.strip()[-2000:]}")
    return DEMO_S / json.loads(out.stdout)["wall_s"]


def _rev(tree: Path) -> str:
    return subprocess.run(["git", "-C", str(tree), "rev-parse", "--short", "HEAD"], check=True, capture_output=True,
                          text=True).stdout.strip()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--base", metavar="REV", help="the earlier commit (checked out with a venv of its own)")
    which.add_argument("--base-tree", metavar="DIR", type=Path, help="an earlier checkout with its .venv")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--periods", type=int, default=3000, help="rig ticks per compute measurement (5 ms each)")
    parser.add_argument("--only", choices=("compute", "lockstep"), help="one of the two figures only")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        base = args.base_tree or prepare(args.base, work)
        try:
            trees = {"base": base, "head": ROOT}
            revs = {name: _rev(tree) for name, tree in trees.items()}
            cpu: dict[str, dict[str, list[dict[str, float]]]] = {n: {r[0]: [] for r in RIGS} for n in trees}
            speed: dict[str, dict[str, list[float]]] = {n: {d[0]: [] for d in DEMOS} for n in trees}
            alone: dict[str, dict[str, list[float]]] = {n: {r[0]: [] for r in RIGS} for n in trees}
            for _ in range(args.rounds):
                for name, tree in trees.items():
                    if args.only != "lockstep":
                        for rig in RIGS:
                            cpu[name][rig[0]].append(compute(tree, rig, args.periods))
                            alone[name][rig[0]].append(core_us(tree, rig))
                    if args.only != "compute":
                        for demo in DEMOS:
                            speed[name][demo[0]].append(demo_speed(tree, demo[1], work))
        finally:
            if args.base_tree is None:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)],
                               capture_output=True)
    b, h = revs["base"], revs["head"]
    print(f"{h} (this checkout) against {b}, medians of {args.rounds} alternating rounds\n")
    if args.only != "lockstep":
        print(f"Compute per 5 ms tick (µs of CPU, this thread; {args.periods} ticks over a move and its settling): "
              "frames in, tick, frames out, record and frames handed to the log; in brackets the gateway's own "
              "`on_frame` + `tick`\n")
        print(f"| crane | {b} p50 | {h} p50 | {b} p99 | {h} p99 | ratio p50 / p99 | goal | rounds p50 {b} / {h} |")
        print("|---|---|---|---|---|---|---|---|")
        for rig in RIGS:
            row = rig[0]
            med = {n: {k: statistics.median(r[k] for r in cpu[n][row]) for k in ("p50", "p99", "own_p50", "own_p99")}
                   for n in trees}
            goal = "—"
            if row == RIGS[0][0]:
                goal = "; ".join(f"{q} ≤ {COMPUTE_GOAL_US[q]:g}: {verdict(med['head'][q], COMPUTE_GOAL_US[q], False)}"
                                 for q in ("p50", "p99"))
            spread = " / ".join(", ".join(f"{r['p50']:.1f}" for r in cpu[n][row]) for n in trees)
            print(f"| {row} | {med['base']['p50']:.1f} ({med['base']['own_p50']:.1f}) | {med['head']['p50']:.1f} "
                  f"({med['head']['own_p50']:.1f}) | {med['base']['p99']:.1f} ({med['base']['own_p99']:.1f}) | "
                  f"{med['head']['p99']:.1f} ({med['head']['own_p99']:.1f}) | "
                  f"{med['head']['p50'] / med['base']['p50']:.2f} / {med['head']['p99'] / med['base']['p99']:.2f} | "
                  f"{goal} | {spread} |")
        print("\nThe gateway core alone (`on_frame` + `tick`), fed a recorded run of 12 s again (µs of CPU per tick, "
              "the least of 5 passes): the same work without the bus, the log and the drive's cache traffic\n")
        print(f"| crane | {b} | {h} | ratio | rounds {b} / {h} |")
        print("|---|---|---|---|---|")
        for rig in RIGS:
            row = rig[0]
            med = {n: statistics.median(alone[n][row]) for n in trees}
            spread = " / ".join(", ".join(f"{v:.1f}" for v in alone[n][row]) for n in trees)
            print(f"| {row} | {med['base']:.1f} | {med['head']:.1f} | {med['head'] / med['base']:.2f} | {spread} |")
        print()
    if args.only != "compute":
        print(f"Lockstep `cranegw demo --json` with its log, {DEMO_S:g} s of crane time (× real time, wall)\n")
        print(f"| demo | {b} | {h} | ratio | goal | rounds {b} / {h} |")
        print("|---|---|---|---|---|---|")
        for name, demo_args, goal in DEMOS:
            med = {n: statistics.median(speed[n][name]) for n in trees}
            spread = " / ".join(", ".join(f"{v:.1f}" for v in speed[n][name]) for n in trees)
            print(f"| {name} (`{' '.join(['cranegw demo', *demo_args])}`) | {med['base']:.1f} | {med['head']:.1f} | "
                  f"{med['head'] / med['base']:.2f} | ≥ {goal:g}×: {verdict(med['head'], goal, True)} | {spread} |")
        print()
    print(command_line("bench.tick_budget", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
