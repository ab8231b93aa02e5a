"""The CANopen path beside the DBC path, measured side by side in one run (issue 13).

    .venv/bin/python -m bench.canopen [--repeats 5] [--seconds 30]

1. The lockstep demo's Table-I indices (`cranegw demo --json` and `cranegw demo --protocol canopen
   --json`: `cranegw.cli.demo.run_demo`). Goal: Table I's columns (xf, θmax, ts, Fa,max, ∫Fa² dt) of the
   CANopen demo within 5 % of the DBC demo's. The other indices are shown beside them; the final error and
   the residual swing are a few sensor steps (10 µm, 0.01°), where a ratio says little. The same for the
   two-axis crane (`config/two-axis.yaml` against `config/canopen-two-axis.yaml`, the diagonal 0.6 m ×
   0.4 m): Table I's columns of each axis, and the planar θmax and ts.
2. Lockstep speed with the MCAP log (the process writer, as `cranegw demo` runs): `--repeats` demos of each
   protocol, alternating, median wall time; and without the log beside it (the loop's own cost: a CANopen
   period has more frames to log, SYNC, TPDO2 and four heartbeat producers, each with its decoded objects).
   Goals: the CANopen path no slower than the DBC path (which is about 12× real time), and ≥ 20× real time.
3. Real time across processes over a `cranegw-hub` (`bench.realtime.measure`: `cranegw run` with timer
   ticks and its log, a `sim-drive` process, the trolley moving 0 ↔ 0.6 m), `--seconds` per protocol, the
   two protocols in alternating rounds: tick lateness and compute (wake-up to the last frame sent) from the
   daemon's own statistics. Goal: compute p99 on the CANopen path ≤ 0.3 ms. Beside it, the gateway core's
   own share of a tick (taking the period's frames and ticking, no bus, no scheduler: `devtools.harness`
   rigs), which a loaded machine disturbs far less, on one axis and on two.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench import command_line
from bench.realtime import measure
from cranegw.cli.demo import run_demo
from cranegw.config import Config, load_config, with_overrides
from cranegw.io.hub import running_hub

ROOT = Path(__file__).resolve().parents[1]
DURATION_S = 15.0
PROTOCOLS = ("dbc", "canopen")
INDICES = ("xf_m", "final_error_m", "theta_max_deg", "tsp_s", "tst_s", "ts_s", "force_max_n",
           "force_sq_integral_n2s", "residual_swing_deg")
TABLE_I = ("xf_m", "theta_max_deg", "ts_s", "force_max_n", "force_sq_integral_n2s")   # the paper's columns
PLANAR_INDICES = ("final_error_m", "theta_max_deg", "ts_s", "residual_swing_deg", "path_deviation_max_m")
PLANAR = ("theta_max_deg", "ts_s")


def _config(protocol: str) -> Config:
    return with_overrides(Config(), protocol=protocol)


def _ratio(a: float | None, b: float | None) -> float:
    """b / a; of a ts, NaN when neither move settled (nothing to compare), infinite when one did not."""
    if a is None or b is None:
        return float("nan") if a is b else float("inf")
    return b / a if a else float("nan")


def _shown(value: float | None) -> str:
    return "— (never settled)" if value is None else f"{value:.6g}"


def _compare(rows: list[tuple[str, float | None, float | None, bool]], what: str) -> list[str]:
    """A table of (index, DBC, CANopen, compared) and the 5 % goal over the compared ones."""
    lines = ["| index | DBC | CANopen | CANopen / DBC | compared |", "|---|---|---|---|---|"]
    worst = 0.0
    for key, a, b, compared in rows:
        ratio = _ratio(a, b)
        if compared and not (a is None and b is None):
            worst = max(worst, abs(ratio - 1.0))
        lines.append(f"| {key} | {_shown(a)} | {_shown(b)} | {ratio:.4f} | {'yes' if compared else ''} |")
    lines.append("")
    lines.append(f"- {what} within 5 % of the DBC demo's: largest difference {100 * worst:.2f} % → "
                 f"{'met' if worst <= 0.05 else 'MISSED'}")
    return lines


def indices() -> list[str]:
    dbc = asyncio.run(run_demo(_config("dbc"))).metrics.as_dict()
    co = asyncio.run(run_demo(_config("canopen"))).metrics.as_dict()
    return _compare([(key, dbc[key], co[key], key in TABLE_I) for key in INDICES],
                    "Table I's indices of the CANopen demo")


def indices_two_axis() -> list[str]:
    targets = (0.6, 0.4)
    dbc = asyncio.run(run_demo(load_config(ROOT / "config/two-axis.yaml"), targets)).metrics.as_dict()
    co = asyncio.run(run_demo(load_config(ROOT / "config/canopen-two-axis.yaml"), targets)).metrics.as_dict()
    rows = [(f"{axis}.{key}", dbc["axes"][axis][key], co["axes"][axis][key], key in TABLE_I)
            for axis in ("trolley", "bridge") for key in INDICES]
    rows += [(key, dbc[key], co[key], key in PLANAR) for key in PLANAR_INDICES]
    return _compare(rows, "Table I's indices per axis and the planar θmax, ts of the two-axis CANopen demo")


def speed(repeats: int) -> list[str]:
    walls: dict[tuple[str, bool], list[float]] = {(p, log): [] for log in (True, False) for p in PROTOCOLS}
    for _ in range(repeats):
        for protocol, log in walls:
            with tempfile.TemporaryDirectory() as tmp:
                walls[(protocol, log)].append(asyncio.run(run_demo(_config(protocol), duration_s=DURATION_S,
                                                                   log_dir=tmp if log else None)).wall_s)
    speeds = {key: DURATION_S / statistics.median(w) for key, w in walls.items()}
    x = {p: speeds[(p, True)] for p in PROTOCOLS}
    bare = {p: speeds[(p, False)] for p in PROTOCOLS}
    return [f"lockstep demo with its MCAP log (process writer), {DURATION_S:g} s of crane time, median of {repeats}, "
            f"alternating: DBC {x['dbc']:.1f}× real time, CANopen {x['canopen']:.1f}× (CANopen / DBC "
            f"{x['canopen'] / x['dbc']:.2f}); without the log: DBC {bare['dbc']:.1f}×, CANopen "
            f"{bare['canopen']:.1f}× (CANopen / DBC {bare['canopen'] / bare['dbc']:.2f})",
            f"- CANopen lockstep speed with the log no lower than the DBC path's: {x['canopen']:.1f}× vs "
            f"{x['dbc']:.1f}× → {'met' if x['canopen'] >= x['dbc'] else 'MISSED'}",
            f"- CANopen lockstep speed with the log ≥ 20× real time: {x['canopen']:.1f}× → "
            f"{'met' if x['canopen'] >= 20 else 'MISSED'}"]


def realtime(seconds: float, rounds: int = 2) -> list[str]:
    results: dict[str, list[dict]] = {p: [] for p in PROTOCOLS}
    with running_hub() as channel, tempfile.TemporaryDirectory() as tmp:
        bus = f"remote:{channel}"
        work = Path(tmp)
        for _ in range(rounds):
            for protocol in PROTOCOLS:
                config = work / f"{protocol}.yaml"
                config.write_text(f"protocol: {protocol}\ndaemon:\n  period_s: 0.005\n")
                drive = subprocess.Popen([sys.executable, "-m", "sim_drive", "--config", str(config), "--bus", bus],
                                         cwd=ROOT, stderr=subprocess.DEVNULL)
                try:
                    results[protocol].append(measure(bus, config, seconds / rounds, True, work))
                finally:
                    drive.terminate()
                    drive.wait(10)
    lines = ["| protocol (5 ms, log on) | ticks | lateness p50 / p99 / max (ms) | missed | compute p50 / p99 (ms) | "
             "CPU (% core) | faults |", "|---|---|---|---|---|---|---|"]
    summary = {}
    for protocol, runs in results.items():
        s = {"ticks": sum(r["ticks_measured"] for r in runs),
             "lat50": statistics.median(r["lateness_p50_ms"] for r in runs),
             "lat99": max(r["lateness_p99_ms"] for r in runs), "latmax": max(r["lateness_max_ms"] for r in runs),
             "missed": sum(r["missed"] for r in runs),
             "c50": statistics.median(r["compute_p50_ms"] for r in runs),
             "c99": max(r["compute_p99_ms"] for r in runs),
             "cpu": statistics.mean(r["cpu_percent"] for r in runs),
             "faults": [r["fault"] for r in runs if r["fault"]]}
        summary[protocol] = s
        lines.append(f"| {protocol} | {s['ticks']} | {s['lat50']:.3f} / {s['lat99']:.3f} / {s['latmax']:.3f} | "
                     f"{s['missed']} | {s['c50']:.3f} / {s['c99']:.3f} | {s['cpu']:.1f} | "
                     f"{'; '.join(s['faults']) or '—'} |")
    c99 = summary["canopen"]["c99"]
    lines += ["", f"- CANopen tick compute p99 ≤ 0.3 ms: {c99:.3f} ms (DBC {summary['dbc']['c99']:.3f} ms) → "
                  f"{'met' if c99 <= 0.3 else 'MISSED'}"]
    return lines


def core_compute(seconds: float = 10.0) -> list[str]:
    """The gateway core per tick on both protocols: `on_frame` for the period's frames plus `tick`, in µs."""
    from devtools.harness import CanopenRig, CoreRig

    two = load_config(ROOT / "config/two-axis.yaml")
    plane = {"trolley": 0.6, "bridge": 0.4}
    lines = ["| protocol | ticks | core per tick p50 / p99 / max (µs) |", "|---|---|---|"]
    rigs = (("dbc", CoreRig(), 0.6), ("canopen", CanopenRig(), 0.6), ("dbc, two axes", CoreRig(two), plane),
            ("canopen, two axes", CanopenRig(two), plane))
    for protocol, rig, target in rigs:
        rig.run_until(lambda rig=rig: rig.gw.ready() and not rig.gw.protocol.not_ready(), 2.0)
        rig.request("enable")
        rig.run(0.05)
        rig.request("move", target)
        spent = [0]
        gw = rig.gw
        on_frame, tick = gw.on_frame, gw.tick

        def timed(fn, spent=spent):
            def call(*args, **kwargs):
                t0 = time.perf_counter_ns()
                try:
                    return fn(*args, **kwargs)
                finally:
                    spent[0] += time.perf_counter_ns() - t0
            return call

        gw.on_frame, gw.tick = timed(on_frame), timed(tick)
        per_tick = []
        for _ in range(round(seconds / rig.period)):
            spent[0] = 0
            rig.step()
            per_tick.append(spent[0] / 1000.0)
        per_tick.sort()
        lines.append(f"| {protocol} | {len(per_tick)} | {per_tick[len(per_tick) // 2]:.1f} / "
                     f"{per_tick[int(0.99 * len(per_tick))]:.1f} / {per_tick[-1]:.1f} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="lockstep demos per protocol (5)")
    parser.add_argument("--seconds", type=float, default=30.0, help="real-time seconds per protocol (30)")
    args = parser.parse_args(argv)
    print("### The demo's Table-I indices\n")
    print("\n".join(indices()))
    print("\n### Two axes: the diagonal 0.6 m × 0.4 m\n")
    print("\n".join(indices_two_axis()))
    print("\n### Lockstep speed with the log\n")
    print("\n".join(speed(args.repeats)))
    print("\n### Real time over cranegw-hub\n")
    print("\n".join(realtime(args.seconds)))
    print("\n### The gateway core's share of a tick (no bus)\n")
    print("\n".join(core_compute()))
    print()
    print(command_line("bench.canopen", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
