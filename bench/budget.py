"""The budget guard (issue 25): the quick budget figures, each against its goal, in a few minutes.

    .venv/bin/python -m bench.budget [--rounds 3]

CI runs this (.ci/run) and prints every goal as met, over it within the 20 % margin, or MISSED (over it by
more than 20 %); a MISSED never fails CI, a crash does. The figures, each a median of `--rounds`:
- per-tick compute: the gateway's own work per 5 ms period (the period's frames in through
  `Gateway.on_frame`, `Gateway.tick` with its command frames out and its tick record), µs of process CPU time
  per period on the frame-by-frame rig (`devtools.harness.CoreRig`, no bus, the collector frozen as in the
  daemon), 1 000 periods from 0.5 s into the move: p50 ≤ 50 µs and p99 ≤ 200 µs for one axis on DBC; the same
  for CANopen and for two axes with the hoist beside it (no goal of their own);
- lockstep speed: crane seconds per wall second of the installed `cranegw demo --json` (15 s after the move,
  its MCAP log on; the wall time is the demo's own `wall_s`): ≥ 30× one axis on DBC, ≥ 20× over CANopen,
  ≥ 15× two axes (config/two-axis.yaml) with the hoist (`--hoist 0.6`);
- log size: the one-axis DBC demo's MCAP bytes per crane hour at full rate (all its files over its ticks ×
  the period): ≤ 30 MB per hour;
- start-up: `bench.startup`'s rig (a `sim-drive` on a `cranegw-hub` already running, then the installed
  `cranegw run`): the control socket answering and the first tick ≤ 1 s after start.
The machine's load moves every figure; CPU time moves less than wall time, so the compute figure is CPU time.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench import command_line
from cranegw.config import Config, load_config, with_overrides

ROOT = Path(__file__).resolve().parents[1]
MARGIN = 0.2
DEMO_S = 15.0
PERIODS = 1000

_CORE = """
import gc, json, statistics, sys, time
from cranegw.config import Config, load_config, with_overrides
from devtools.harness import CanopenRig, CoreRig
cfg = with_overrides(load_config(sys.argv[1]) if sys.argv[1] else Config(), **json.loads(sys.argv[4]))
hoist = json.loads(sys.argv[2])
if hoist and cfg.hoist.drive == "none":  # as `cranegw demo --hoist` gives it one
    cfg = with_overrides(cfg, hoist={"drive": "velocity"})
rig = (CanopenRig if cfg.protocol == "canopen" else CoreRig)(cfg)
gw = rig.gw
spent = [0.0]
clock = time.process_time
for name in ("on_frame", "tick"):
    def timed(*args, _f=getattr(gw, name), **kwargs):
        t0 = clock()
        result = _f(*args, **kwargs)
        spent[0] += clock() - t0
        return result
    setattr(gw, name, timed)
if not rig.run_until(lambda: gw.ready() and not gw.protocol.not_ready(), 20.0):
    raise SystemExit(f"not ready: {gw.protocol.not_ready()} {gw.fault}")
if not rig.request("enable")["ok"] or not rig.run_until(lambda: gw.state.value == "HOLDING", 2.0):
    raise SystemExit(f"not enabled: {gw.state.value} {gw.fault}")
targets = {a.name: t for a, t in zip(gw.axes, (0.6, 0.4))}
reply = rig.request("move", {**targets, "hoist": hoist} if hoist else targets)
if not reply["ok"]:
    raise SystemExit(f"move refused: {reply}")
rig.run(0.5)
gc.collect(); gc.freeze()
periods = []
for _ in range(int(sys.argv[3])):
    spent[0] = 0.0
    rig.step(1)
    periods.append(spent[0] * 1e6)
if gw.state.value != "MOVING":
    raise SystemExit(f"the move ended before the measurement did: {gw.state.value}")
periods.sort()
print(json.dumps({"p50_us": statistics.median(periods), "p99_us": periods[int(len(periods) * 0.99)]}))
"""

# (label, config file or "", its overrides, the move's rope targets, demo arguments, lockstep goal ×)
CRANES = [
    ("one axis, DBC", "", {}, [], [], 30.0),
    ("one axis, CANopen", "", {"protocol": "canopen"}, [], ["--protocol", "canopen"], 20.0),
    ("two axes with the hoist, DBC", "config/two-axis.yaml", {}, [0.6],
     ["--config", "config/two-axis.yaml", "--hoist", "0.6"], 15.0),
]


def verdict(value: float, goal: float, at_most: bool) -> str:
    """met; over the goal but within the margin; or MISSED (beyond it by more than the margin)."""
    if (value <= goal) if at_most else (value >= goal):
        return "met"
    over = value / goal - 1 if at_most else goal / value - 1
    return f"over by {100 * over:.0f} %, within the 20 % margin" if over <= MARGIN else "MISSED"


def core_work(config: str, overrides: dict, hoist: list[float]) -> dict[str, float]:
    out = subprocess.run([sys.executable, "-c", _CORE, str(ROOT / config) if config else "", json.dumps(hoist),
                          str(PERIODS), json.dumps(overrides)], cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"the rig of {config or 'the built-in config'} {overrides}: {out.stderr.strip()}")
    return json.loads(out.stdout)


def demo(config: str, overrides: dict, args: list[str], work: Path) -> tuple[float, int]:
    """(crane seconds per wall second, MCAP bytes per crane hour) of one `cranegw demo --json` on `config`."""
    log_dir = work / f"demo-{time.monotonic_ns()}"
    out = subprocess.run([str(Path(sys.executable).parent / "cranegw"), "demo", "--json", "--duration",
                          str(DEMO_S), "--log-dir", str(log_dir), *args], cwd=ROOT, capture_output=True, text=True,
                         check=True)
    result = json.loads(out.stdout)
    cfg = with_overrides(load_config(ROOT / config) if config else Config(), **overrides)
    crane_s = result["ticks"] * cfg.daemon.period_s
    size = sum(Path(p).stat().st_size for p in result["log"])
    return crane_s / result["wall_s"], round(size / crane_s * 3600)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args(argv)
    from bench.startup import Rig

    started = time.perf_counter()
    compute: dict[str, list[dict]] = {label: [] for label, *_ in CRANES}
    speed: dict[str, list[float]] = {label: [] for label, *_ in CRANES}
    log_bytes: list[int] = []
    ready: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        rig = Rig(ROOT)
        try:
            for _ in range(args.rounds):
                for label, config, overrides, hoist, demo_args, _goal in CRANES:
                    compute[label].append(core_work(config, overrides, hoist))
                    x, per_hour = demo(config, overrides, demo_args, work)
                    speed[label].append(x)
                    if label == CRANES[0][0]:
                        log_bytes.append(per_hour)
                times = rig.start_once(work)
                ready.append(max(times["socket_s"], times["tick_s"]))
        finally:
            rig.close()
    print(f"Medians of {args.rounds} rounds (rounds in brackets); {time.perf_counter() - started:.0f} s in all.\n")
    print("| crane | gateway work per period p50 / p99 (µs CPU) | lockstep demo with its log (× real time) |")
    print("|---|---|---|")
    for label, *_ in CRANES:
        p50 = statistics.median(r["p50_us"] for r in compute[label])
        p99 = statistics.median(r["p99_us"] for r in compute[label])
        spread = ", ".join(f"{r['p50_us']:.0f}/{r['p99_us']:.0f}" for r in compute[label])
        print(f"| {label} | {p50:.0f} / {p99:.0f} ({spread}) "
              f"| {statistics.median(speed[label]):.1f} ({', '.join(f'{v:.1f}' for v in speed[label])}) |")
    print()
    one = CRANES[0][0]
    p50 = statistics.median(r["p50_us"] for r in compute[one])
    p99 = statistics.median(r["p99_us"] for r in compute[one])
    print(f"- per-tick compute p50 ≤ 50 µs (one axis, DBC): {p50:.0f} µs → {verdict(p50, 50, True)}")
    print(f"- per-tick compute p99 ≤ 200 µs (one axis, DBC): {p99:.0f} µs → {verdict(p99, 200, True)}")
    for label, *_, goal in CRANES:
        x = statistics.median(speed[label])
        print(f"- lockstep ≥ {goal:g}× ({label}, with its log): {x:.1f}× → {verdict(x, goal, False)}")
    mb = statistics.median(log_bytes) / 1e6
    print(f"- log ≤ 30 MB per hour (one axis, DBC, full rate): {mb:.1f} MB/h → {verdict(mb, 30, True)}")
    up = statistics.median(ready)
    print(f"- daemon ready (control socket up and first tick) ≤ 1 s after start: {up:.2f} s "
          f"({', '.join(f'{v:.2f}' for v in ready)}) → {verdict(up, 1.0, True)}")
    print(command_line("bench.budget", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
