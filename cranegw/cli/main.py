"""cranegw: the CAN-bus drive gateway for overhead cranes (online anti-sway trajectory, PD force control)."""

from __future__ import annotations

import argparse
import json
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can

from cranegw.cli import exitcodes
from cranegw.cli.exitcodes import ExitCode
from cranegw.cli.operator import add_operator_commands, finite_float, positive_float
from cranegw.config import (
    PLANNERS,
    PROTOCOLS,
    TICK_SOURCES,
    Config,
    ConfigError,
    axis_names,
    field_name,
    load_config,
    with_overrides,
)
from cranegw.control.commands import MoveRefused

if TYPE_CHECKING:
    from cranegw.log.integrity import LogHealth

INDEX_MEANING = {
    "xf_m": "final trolley position, m", "final_error_m": "xf − target, m",
    "theta_max_deg": "largest swing angle, °", "tsp_s": "swing within 0.5° for good from, s",
    "tst_s": "trolley within tolerance of xf for good from, s", "ts_s": "settling time max(tsp, tst), s",
    "force_max_n": "largest drive force, N", "force_sq_integral_n2s": "∫Fa² dt, N²·s",
    "residual_swing_deg": "largest swing in the last 3 s, °",
    "settled": "reached the target and settled within the record (ts given)",
    "variation_n_per_6s": "Fa total variation from ts to the end, N per 6 s",
    "reversals": "Fa reversals beyond ±0.05 N from ts to the end",
}
PLANAR_MEANING = {   # the top-level indices of a crane with several axes (theirs: under `axes`)
    **INDEX_MEANING,
    "xf_m": "final position of each axis, m", "final_error_m": "distance from xf to the target, m",
    "theta_max_deg": "largest swing magnitude √(θx²+θy²), °",
    "tst_s": "every axis within tolerance of xf for good from, s",
    "force_max_n": "largest force of any drive, N", "force_sq_integral_n2s": "∫ΣFa² dt over the drives, N²·s",
    "residual_swing_deg": "largest swing magnitude in the last 3 s, °",
    "path_deviation_max_m": "largest distance from the straight line start → target, m",
}
AXIS_MEANING = {**INDEX_MEANING, "xf_m": "final position of the axis, m",
                "theta_max_deg": "largest swing angle in the axis's direction, °",
                "tst_s": "the axis within tolerance of xf for good from, s"}


def print_metrics(metrics: dict, indent: str = "  ", meaning: dict[str, str] | None = None) -> None:
    meaning = meaning or (PLANAR_MEANING if "axes" in metrics else INDEX_MEANING)
    for key, value in metrics.items():
        if key == "axes":
            for axis, indices in value.items():
                print(f"{indent}{axis}:")
                print_metrics(indices, indent + "  ", AXIS_MEANING)
            continue
        if value is None:
            shown = "— (never settled)"
        elif isinstance(value, bool):
            shown = "yes" if value else "no"
        elif isinstance(value, list):
            shown = ", ".join(f"{v:.6g}" for v in value)
        else:
            shown = f"{value:.6g}"
        print(f"{indent}{key:24s} {shown:18s} {meaning.get(key, '')}")


DEFAULT_TARGETS = {1: (0.6,), 2: (0.6, 0.4)}   # the paper's move; on two axes the 0.6 m × 0.4 m diagonal


def _targets(cfg: Config, values: list[float] | None) -> tuple[float, ...]:
    """--target: one value per axis of the configured crane (m)."""
    names = axis_names(cfg)
    if values is None:
        return DEFAULT_TARGETS[len(names)]
    if len(values) != len(names):
        raise ValueError(f"--target takes {len(names)} value(s), one per axis ({', '.join(names)}); got "
                         f"{len(values)}")
    return tuple(values)


def _shown(targets: tuple[float, ...]) -> str:
    return ", ".join(f"{x:g}" for x in targets) + " m"


def _json_target(targets: tuple[float, ...]) -> float | list[float]:
    return targets[0] if len(targets) == 1 else list(targets)


def _config(args: argparse.Namespace) -> Config:
    """The config file (or the built-in defaults) with the command line's overrides written into it, so that
    the log's metadata and a rerun see what really ran."""
    cfg = load_config(args.config)
    if getattr(args, "planner", None):
        cfg = with_overrides(cfg, planner={"kind": args.planner})
    if getattr(args, "protocol", None):
        cfg = with_overrides(cfg, protocol=args.protocol)
    if getattr(args, "hoist", None) and cfg.hoist.drive == "none":
        cfg = with_overrides(cfg, hoist={"drive": "velocity"})
    return cfg


HOIST_HELP = ("rope target(s) of the same move, m: L, or L1 L2 to lift (or lower) to L1 at once and reach L2 as the "
              "travel ends; a crane whose config has no hoist drive gets one in velocity mode (hoist.*, "
              "docs/HOISTING.md)")


def _hoist_json(cfg: Config, hoist: Sequence[float] | None) -> dict:
    return {"hoist_m": list(hoist), "hoist_drive": cfg.hoist.drive} if hoist else {}


def _with_standstill(metrics: dict, trace: Any, standstill_force: Any) -> dict:
    """The metrics with the force at standstill after the move's settling time: of the one drive, or of
    each axis's drive under `axes`."""
    t, settled = trace.array("time_s"), metrics["ts_s"]
    if "axes" not in metrics:
        return {**metrics, **standstill_force(t, trace.array("force_n"), settled).as_dict()}
    for axis, indices in metrics["axes"].items():
        indices.update(standstill_force(t, trace.array(field_name(axis, "force_n")), settled).as_dict())
    return metrics


def _settled_code(metrics: dict, targets: tuple[float, ...], duration_s: float) -> int:
    """OK, or TIMEOUT (as `move --wait`) with the reason when the move did not settle within its record."""
    if metrics["settled"]:
        return ExitCode.OK
    print(f"cranegw: the move to {_shown(targets)} did not settle within {duration_s:g} s (final error "
          f"{metrics['final_error_m']:+.4g} m, residual swing {metrics['residual_swing_deg']:.3g}°)", file=sys.stderr)
    return ExitCode.TIMEOUT


def _cmd_simulate(args: argparse.Namespace) -> int:
    from cranegw.analysis.plotting import plot_simulation
    from cranegw.analysis.simulation import simulate
    from cranegw.core.metrics import standstill_force

    cfg = _config(args)
    targets = _targets(cfg, args.target)
    result = simulate(cfg, targets, args.duration, args.kinematic, hoist=tuple(args.hoist or ()))
    metrics = _with_standstill(result.metrics.as_dict(), result.trace, standstill_force)
    if args.csv:
        result.trace.write_csv(args.csv)
    if args.plot:
        mode = "kinematic" if args.kinematic else "closed loop"
        plot_simulation(args.plot, result.trace, cfg.sim.plant(cfg.crane).rope_length_m,
                        f"cranegw simulate: {result.planner}, {mode}, target {_shown(targets)}")
    if args.json:
        print(json.dumps({"planner": result.planner, "kinematic": result.kinematic,
                          "target_m": _json_target(targets), **_hoist_json(cfg, args.hoist), **metrics}))
    else:
        print(f"planner {result.planner} ({'kinematic' if args.kinematic else 'closed loop'}), "
              f"target {_shown(targets)}, {args.duration:g} s; the paper's Table-I indices and the force at "
              "standstill:")
        print_metrics(metrics)
        for what, path in (("plot", args.plot), ("CSV", args.csv)):
            if path:
                print(f"  {what}: {path}")
    return _settled_code(metrics, targets, args.duration)


def _cmd_run(args: argparse.Namespace) -> int:
    import asyncio

    from cranegw.daemon.service import StartError, serve
    from cranegw.io.bus import parse_bus_spec
    from cranegw.io.logfmt import setup_logging

    setup_logging(args.verbose)
    cfg = _config(args)
    if args.bus:
        interface, channel = parse_bus_spec(args.bus)
        cfg = with_overrides(cfg, bus={"interface": interface, "channel": channel})
    daemon = {key: value for key, value in (("socket", args.socket), ("log_dir", args.log_dir),
                                            ("state_file", args.state_file),
                                            ("tick_source", args.tick_source), ("foxglove", args.foxglove),
                                            ("metrics", args.metrics), ("opcua", args.opcua)) if value is not None}
    if daemon:
        cfg = with_overrides(cfg, daemon=daemon)
    try:
        return asyncio.run(serve(cfg))
    except StartError:      # logged by the daemon
        return ExitCode.UNAVAILABLE


def _cmd_demo(args: argparse.Namespace) -> int:
    import asyncio

    from cranegw.analysis.plotting import plot_demo
    from cranegw.cli.demo import run_demo

    cfg = _config(args)
    if args.manual:
        return _manual_demo(cfg, args)
    if args.commission:
        from cranegw.cli.commission import commission_demo

        return commission_demo(cfg, args)
    if args.cycle:
        return _cycle_demo(cfg, args)
    args.duration = args.duration or 15.0
    targets = _targets(cfg, args.target)
    hoist = tuple(args.hoist or ())
    plant = load_config(args.plant) if args.plant else None
    result = asyncio.run(run_demo(cfg, targets, args.duration, realtime=args.realtime, log_dir=args.log_dir,
                                  hoist=hoist, plant=plant, opcua=args.opcua))
    metrics = result.metrics.as_dict()
    kind = result.daemon.gateway.law.planner.kind
    plot = args.plot or str(result.log_dir / "demo.png")
    plot_demo(plot, result.records, axis_names(cfg), cfg.crane.rope_length_m, f"cranegw demo: {kind} over CAN "
              f"({'real time' if args.realtime else 'lockstep'}), target {_shown(targets)}")
    if args.json:
        print(json.dumps({"planner": kind, "target_m": _json_target(targets), **_hoist_json(cfg, args.hoist),
                          **metrics, "log": [str(p) for p in result.log_paths], "plot": plot,
                          "wall_s": result.wall_s, "ticks": result.daemon.stats.ticks}))
    else:
        print(f"demo: {kind} over a virtual CAN bus with the simulated drive, "
              f"{'real time' if args.realtime else 'lockstep'}: {args.duration:g} s in {result.wall_s:.2f} s wall; "
              "the paper's Table-I indices:")
        print_metrics(metrics)
        print(f"  MCAP log: {', '.join(str(p) for p in result.log_paths)}")
        print(f"  plot:     {plot}")
    return _settled_code(metrics, targets, args.duration)


def _cmd_opcua_passwd(args: argparse.Namespace) -> int:
    import getpass

    from cranegw.daemon.opcuausers import set_password

    if args.password_stdin:
        password = sys.stdin.readline().rstrip("\n")
    else:
        password = getpass.getpass(f"password of {args.user}: ")
        if getpass.getpass("again: ") != password:
            raise ValueError("the two passwords differ: nothing written")
    set_password(args.file, args.user, password)
    print(f"{args.file}: {args.user} set")
    return ExitCode.OK


def _manual_demo(cfg: Config, args: argparse.Namespace) -> int:
    import asyncio
    import dataclasses

    from cranegw.cli.demo import run_manual_demo
    from cranegw.config.profile import load_profile

    if args.target or args.hoist or args.realtime or args.opcua:
        raise ValueError("demo --manual plays a master-switch profile in lockstep: no --target, --hoist, --realtime, "
                         "--opcua")
    profile = load_profile(args.manual)
    result = asyncio.run(run_manual_demo(cfg, profile, log_dir=args.log_dir))
    release = dataclasses.asdict(result.release)
    kind = result.daemon.gateway.law.planner.kind
    if args.json:
        print(json.dumps({"planner": kind, "protocol": cfg.protocol, "mode": "MANUAL", "profile": str(args.manual),
                          "release": release, "log": [str(p) for p in result.log_paths], "wall_s": result.wall_s,
                          "ticks": result.daemon.stats.ticks}))
    else:
        print(f"demo --manual: {kind} over a virtual CAN bus, the simulated master switch playing {args.manual}, "
              f"lockstep: {profile.end_s:g} s in {result.wall_s:.2f} s wall; the release figures:")
        for key, value in release.items():
            print(f"  {key:24s} {value:.4f}")
        print(f"  MCAP log: {', '.join(str(p) for p in result.log_paths)}")
    return ExitCode.OK


def _cycle_demo(cfg: Config, args: argparse.Namespace) -> int:
    import asyncio

    from cranegw.cli.demo import run_cycle_demo
    from cranegw.config.cycle import load_cycle

    if args.target or args.hoist or args.realtime or args.manual or args.opcua:
        raise ValueError("demo --cycle runs the cycle file's targets in lockstep: no --target, --hoist, --realtime, "
                         "--manual, --opcua")
    cycle = load_cycle(args.cycle, axis_names(cfg), cfg.hoist.drive != "none")
    result = asyncio.run(run_cycle_demo(cfg, cycle, log_dir=args.log_dir, max_s=args.duration or 900.0))
    kind = result.daemon.gateway.law.planner.kind
    state, clear = result.cycle["state"], result.clearance
    if args.json:
        print(json.dumps({"planner": kind, "protocol": cfg.protocol, "mode": "SEMIAUTOMATIC", "cycle": cycle.name,
                          "file": str(args.cycle), "state": state, "reason": result.cycle["reason"],
                          "entries": result.entries, "clearance": clear, "log": [str(p) for p in result.log_paths],
                          "wall_s": result.wall_s, "ticks": result.daemon.stats.ticks}))
    else:
        print(f"demo --cycle: {kind} over a virtual CAN bus ({cfg.protocol}), cycle {cycle.name} from {args.cycle}, "
              f"lockstep, {result.wall_s:.2f} s wall: {state}")
        for e in result.entries:
            arrival = "—" if e["arrival_s"] is None else f"{e['arrival_s']:.2f} s"
            swing = "—" if e["residual_swing_deg"] is None else f"{e['residual_swing_deg']:.3f}°"
            print(f"  {e['index']:>2} {e['name']:16s} {e['state']:8s} arrival {arrival:>9s}  residual swing "
                  f"{swing}" + (f"  ({e['reason']})" if e["reason"] else ""))
        if clear["zone"] is not None:
            print(f"  smallest clearance {clear['smallest_clearance_m']:.3f} m to zone {clear['zone']} (margin "
                  f"{clear['margin_m']:g} m) at {clear['at_s']:.2f} s; margins "
                  + ("kept" if clear["margins_kept"] else f"BREACHED: {clear['first_breach']}"))
        print(f"  MCAP log: {', '.join(str(p) for p in result.log_paths)}")
    if state != "done" or not clear["margins_kept"]:
        print(f"cranegw: the cycle {cycle.name} {state}" + (f": {result.cycle['reason']}" if result.cycle["reason"]
              else "") + ("" if clear["margins_kept"] else f"; a zone's margin was breached: {clear['first_breach']}"),
              file=sys.stderr)
        return ExitCode.FAILED
    return ExitCode.OK


def _damage_exit(args: argparse.Namespace, health: LogHealth, done: int = ExitCode.OK) -> int:
    """`done`, or DAMAGED_LOG for a damaged log unless --allow-damaged (the report is printed already)."""
    if not health.damaged or args.allow_damaged:
        return done
    print(f"cranegw replay: the log is damaged (exit {ExitCode.DAMAGED_LOG.value}; --allow-damaged accepts what "
          "could be read)", file=sys.stderr)
    return ExitCode.DAMAGED_LOG


def _print_lines(lines: list[str], out: Any = None) -> None:
    for line in lines:
        print(line, file=out or sys.stdout)


def _cmd_replay(args: argparse.Namespace) -> int:
    from cranegw.analysis import replay
    from cranegw.core.metrics import SettleRule
    from cranegw.log.canframes import export_candump
    from cranegw.log.integrity import LogHealth
    from cranegw.log.reader import log_files

    for name in args.files:
        if not Path(name).exists():
            raise ValueError(f"{name}: no such file or directory")
    if args.start is not None and args.end is not None and args.end <= args.start:
        raise ValueError(f"--end {args.end:g} must be after --start {args.start:g}")
    files = log_files(args.files)
    if not files:
        raise ValueError(f"no MCAP files in {', '.join(args.files)}")
    if args.recover:
        from cranegw.log.recovery import recover

        out_dir = Path(args.recover)
        out_dir.mkdir(parents=True, exist_ok=True)
        for path in files:
            health = LogHealth()
            print(f"{path.name}: {recover(path, out_dir / path.name, health)} messages → {out_dir / path.name}")
            for damage in health.damage:
                print(f"  not copied: byte {damage.offset}: {damage.what}")
            if health.damaged:
                print("  (the copy is a whole file: replaying it no longer reports this loss)")
        return ExitCode.OK
    files, note = replay.select_run(files)
    if note:
        print(f"cranegw replay: {note}", file=sys.stderr)
    if args.play:
        from cranegw.io.bus import parse_bus_spec

        interface, channel = parse_bus_spec(args.play)
        health = LogHealth()
        with can.Bus(interface=interface, channel=channel) as bus:
            sent = replay.play(files, bus, args.speed, args.loop, args.start, args.end, health)
        print(f"sent {sent} frames to {args.play}")
        _print_lines(replay.health_lines(health))
        return _damage_exit(args, health)
    if args.export_candump:
        health = LogHealth()
        with open(args.export_candump, "w", encoding="utf-8") as out:
            n = export_candump(files, out, health=health)
        print(f"wrote {n} frames to {args.export_candump}")
        _print_lines(replay.health_lines(health))
        return _damage_exit(args, health)
    run = replay.load_run(files, args.start, args.end)
    loss = replay.loss_report(run)
    if not run.ticks:
        _print_lines(replay.loss_lines(run), sys.stderr)
        if run.health.damaged and not args.allow_damaged:
            print("cranegw replay: no readable ticks in a damaged log", file=sys.stderr)
            return ExitCode.DAMAGED_LOG
        raise RuntimeError(f"{', '.join(str(f) for f in files)}: no readable ticks (a file cut short before its "
                           "first chunk, a damaged log, or a window without ticks)")
    if args.rerun:
        replay.require_numbered(files)
        try:
            cfg = load_config(args.config) if args.config else replay.config_of(files)
        except ValueError:
            if args.config or not run.health.damaged:
                raise
            _print_lines(replay.loss_lines(run))
            print("cranegw replay: the logged config is unreadable (damaged): rerun with --config", file=sys.stderr)
            return ExitCode.DAMAGED_LOG
        result = replay.rerun(files, cfg)
        print(f"rerun: {result.ticks} commands compared{' (up to the first lost chunk)' if result.gap else ''}, "
              f"{result.differing} differ, largest difference {result.worst_force_n:.6g} N"
              + (f"; first: {result.first_difference}" if result.first_difference else ""))
        _print_lines(replay.rerun_gap_lines(result, loss) + replay.loss_lines(run))
        if result.differing:
            return ExitCode.FAILED
        return _damage_exit(args, run.health, ExitCode.OK if result.ticks > 0 else ExitCode.FAILED)
    try:
        cfg = replay.config_of(files)
    except ValueError:
        if not run.health.damaged:
            raise
        cfg = Config()
        print("cranegw replay: the logged config is unreadable (damaged): the moves are analysed with the built-in "
              "default's settle rule and axes", file=sys.stderr)
    summary = replay.analyse(run, SettleRule.from_config(cfg), axis_names(cfg))
    written = {}
    if args.csv:
        replay.write_csv(run, args.csv)
        written["csv"] = args.csv
    if args.plot:
        replay.plot(run, args.plot, axis_names(cfg), cfg.crane.rope_length_m)
        written["plot"] = args.plot
    if args.json:
        print(replay.summary_json({**summary, "loss": loss, **written}))
    else:
        replay.print_summary(summary, files)
        _print_lines(replay.loss_lines(run))
        _print_lines([f"{what}: {path}" for what, path in written.items()])
    return _damage_exit(args, run.health)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cranegw", description=__doc__, epilog=exitcodes.summary(),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sim = sub.add_parser("simulate", help="run planner, controller and crane model offline, without CAN")
    sim.add_argument("--config", help="YAML config (default: built-in, the paper's crane)")
    sim.add_argument("--planner", choices=PLANNERS, help="override planner.kind")
    sim.add_argument("--target", type=finite_float, nargs="+", metavar="M",
                     help="target position of each axis, m (0.6; on a two-axis crane two values, 0.6 0.4)")
    sim.add_argument("--hoist", type=finite_float, nargs="+", metavar="L", help=HOIST_HELP)
    sim.add_argument("--duration", type=positive_float, default=15.0, help="simulated time, s (15)")
    sim.add_argument("--kinematic", action="store_true",
                     help="the paper's kinematic simulation (planned acceleration into (4), no forces)")
    sim.add_argument("--json", action="store_true", help="print one JSON object with the Table-I indices")
    sim.add_argument("--plot", metavar="OUT.png", help="draw position, swing angle and force")
    sim.add_argument("--csv", metavar="OUT.csv", help="write the per-tick signals")
    sim.set_defaults(func=_cmd_simulate)

    run = sub.add_parser("run", help="the gateway daemon (foreground; systemd Type=notify)")
    run.add_argument("--config", help="YAML config (default: built-in, the paper's crane)")
    run.add_argument("--bus", metavar="INTERFACE:CHANNEL",
                     help="override bus.*: socketcan:can0, socketcan:vcan0, virtual:demo, remote:ws://127.0.0.1:54701/")
    run.add_argument("--socket", metavar="PATH", help="override daemon.socket (control socket path)")
    run.add_argument("--log-dir", metavar="DIR", help="override daemon.log_dir (MCAP files)")
    run.add_argument("--state-file", metavar="FILE",
                     help="override daemon.state_file (the variable no-go zones, kept across restarts)")
    run.add_argument("--planner", choices=PLANNERS, help="override planner.kind")
    run.add_argument("--protocol", choices=PROTOCOLS, help="override protocol (the drive protocol on the bus)")
    run.add_argument("--tick-source", choices=TICK_SOURCES, help="override daemon.tick_source")
    run.add_argument("--foxglove", metavar="[HOST:]PORT",
                     help="override daemon.foxglove: stream the log's channels live to Foxglove/Lichtblick over "
                          "WebSocket (HOST 127.0.0.1 unless given; off by default)")
    run.add_argument("--metrics", metavar="[HOST:]PORT",
                     help="override daemon.metrics: serve Prometheus metrics at http://HOST:PORT/metrics (HOST "
                          "127.0.0.1 unless given; off by default)")
    run.add_argument("--opcua", metavar="[HOST:]PORT",
                     help="override daemon.opcua: serve the crane over OPC UA (OPC 40020) at opc.tcp://HOST:PORT/ "
                          "(HOST 127.0.0.1 unless given; off by default; docs/OPCUA.md)")
    run.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    run.set_defaults(func=_cmd_run)

    demo = sub.add_parser("demo", help="daemon + simulated drive in one process on a virtual bus: move to 0.6 m")
    demo.add_argument("--config", help="YAML config (default: built-in, the paper's crane)")
    demo.add_argument("--planner", choices=PLANNERS, help="override planner.kind")
    demo.add_argument("--protocol", choices=PROTOCOLS, help="override protocol (the drive protocol on the bus)")
    demo.add_argument("--target", type=finite_float, nargs="+", metavar="M",
                      help="target position of each axis, m (0.6; on a two-axis crane two values, 0.6 0.4)")
    demo.add_argument("--hoist", type=finite_float, nargs="+", metavar="L", help=HOIST_HELP)
    demo.add_argument("--duration", type=positive_float, help="time recorded after the move, s (15); --cycle: the "
                                                              "longest the cycle may take (900)")
    demo.add_argument("--realtime", action="store_true", help="timer ticks in real time instead of lockstep")
    demo.add_argument("--json", action="store_true", help="print one JSON object (keys as simulate --json)")
    demo.add_argument("--plot", metavar="OUT.png", help="plot file (default: demo.png in the log directory)")
    demo.add_argument("--log-dir", metavar="DIR", default="./cranegw-logs", help="MCAP log directory (./cranegw-logs)")
    demo.add_argument("--plant", metavar="CONFIG",
                      help="the simulated crane's true parameters (masses, friction, rope, sensors) from this config; "
                           "the gateway keeps --config's")
    demo.add_argument("--commission", action="store_true",
                      help="commission the simulated crane (`cranegw commission`, lockstep), then validate the "
                           "identified config with a move; with --plant, a crane unlike the gateway's config")
    demo.add_argument("--range", type=finite_float, nargs=2, metavar=("A", "B"), default=(-0.05, 1.0),
                      help="--commission: every motion within A … B, m (-0.05 1.0)")
    demo.add_argument("--speed-cap", type=positive_float, default=0.8, metavar="F",
                      help="--commission: top speed as a fraction of limits.rated_speed_m_s (0.8)")
    demo.add_argument("--manual", metavar="PROFILE.yaml",
                      help="manual mode instead of a move: the simulated master switch plays this profile "
                           "(config/manual-release.yaml), and the release figures are reported")
    demo.add_argument("--cycle", metavar="CYCLE.yaml",
                      help="a semi-automatic cycle instead of a move: the cycle file's entries in turn over the "
                           "config's zones (config/cycle-hoist.yaml; entries that wait for a confirmation get it at "
                           "once); every entry and the load's smallest clearance to a zone are reported")
    demo.add_argument("--opcua", metavar="[HOST:]PORT",
                      help="serve the demo's crane over OPC UA at opc.tcp://HOST:PORT/ while the demo runs "
                           "(the daemon.opcua_* keys apply)")
    demo.set_defaults(func=_cmd_demo)

    passwd = sub.add_parser("opcua-passwd", help="add a user of the OPC UA server to its users file, or change the "
                                                 "password (stored as a scrypt hash)")
    passwd.add_argument("file", metavar="FILE", help="the users file (daemon.opcua_users)")
    passwd.add_argument("user", metavar="USER", help="the user's name")
    passwd.add_argument("--password-stdin", action="store_true",
                        help="read the password from the first line of stdin instead of asking twice")
    passwd.set_defaults(func=_cmd_opcua_passwd)

    rep = sub.add_parser("replay", help="analyse, re-send or re-run MCAP logs (a rotated set reads as one run)")
    rep.add_argument("files", nargs="+", metavar="FILE", help="MCAP files or log directories")
    rep.add_argument("--json", action="store_true", help="print one JSON object")
    rep.add_argument("--plot", metavar="OUT.png", help="planned and actual position, swing, force, tick lateness")
    rep.add_argument("--csv", metavar="OUT.csv", help="write the tick records")
    rep.add_argument("--start", type=finite_float, metavar="S", help="from S seconds after the log's start")
    rep.add_argument("--end", type=finite_float, metavar="S", help="up to S seconds after the log's start")
    rep.add_argument("--play", metavar="INTERFACE:CHANNEL", help="re-send the logged frames onto a bus")
    rep.add_argument("--speed", type=positive_float, default=1.0, help="--play speed factor (1)")
    rep.add_argument("--loop", action="store_true", help="--play over and over")
    rep.add_argument("--rerun", action="store_true",
                     help="feed the logged inputs through a fresh gateway of the current code; exit 0 only if "
                          "every command agrees bit for bit")
    rep.add_argument("--config", help="--rerun with this config instead of the one logged in the file")
    rep.add_argument("--export-candump", metavar="OUT.log", help="write can-utils candump -l format")
    rep.add_argument("--allow-damaged", action="store_true",
                     help="exit as for an intact log when the log is damaged (what was lost is reported all the same)")
    rep.add_argument("--recover", metavar="OUT_DIR",
                     help="rewrite each file (one cut short by a crash too) finished and indexed into OUT_DIR, "
                          "for the viewers")
    rep.set_defaults(func=_cmd_replay)

    add_operator_commands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except MoveRefused as exc:    # as the daemon refuses it: `move` exits with the same code
        print(f"cranegw: refused: {exc}", file=sys.stderr)
        return ExitCode.REFUSED
    except (ConfigError, ValueError) as exc:
        print(f"cranegw: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    except OSError as exc:
        print(f"cranegw: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "), file=sys.stderr)
        return ExitCode.USAGE
    except RuntimeError as exc:  # the operation ran and failed: a demo that faulted, a log that cannot be finished
        print(f"cranegw: {exc}", file=sys.stderr)
        return ExitCode.FAILED


# the commands that serve clients: a peer that hangs up must cost its connection, never the process
SERVING_COMMANDS = frozenset({"run", "demo"})


def entry(argv: Sequence[str] | None = None) -> int:
    """The `cranegw` command: `main` as a process of its own."""
    args = sys.argv[1:] if argv is None else list(argv)
    if not SERVING_COMMANDS.intersection(args[:1]):
        # `cranegw status | head` ends quietly, like any CLI tool (only here: a library caller keeps its own)
        signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    return main(args)


if __name__ == "__main__":
    sys.exit(entry())
