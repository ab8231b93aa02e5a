"""The operator commands of `cranegw`: they talk to a running daemon over its control socket.

The socket is `--socket PATH`, else `$CRANEGW_SOCKET`, else daemon.socket's default
(/run/cranegw/cranegw.sock). `config check FILE` validates a config and its frame mapping offline.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
from typing import Any, TextIO

from cranegw.cli.exitcodes import ExitCode
from cranegw.control.client import ControlClient, NoDaemon, default_socket
from cranegw.control.commands import COMMANDS, TargetError, finite_metres, move_target

WAIT_POLL_S = 0.05
BOOT_WAIT_S = 60.0        # a node's boot: its boot-up may take seconds (canopen.<node>.boot_timeout_s)
BOOT_POLL_S = 0.5
ENABLE_WAIT_S = 10.0      # the drive's own step timeouts (canopen.state_timeout_s, 0.5 s) fault well before
WATCH_REFRESH_S = 0.25
JOG_MIN_REFRESH_S = 0.002  # the fastest a jog refreshes (a lockstep daemon's clock far ahead of the wall clock)


class JogPacer:
    """The wall time between jog refreshes that keeps more than three refreshes per deadman timeout in the
    daemon's time, which the deadman counts (in lockstep it runs faster than the wall clock, or slower): each
    reply carries the daemon's clock `t`, and the interval follows the daemon time that passed between two."""

    def __init__(self, reply: dict[str, Any]):
        self.timeout_s = reply.get("command_timeout_s", 0.3)
        self.interval_s = JOG_MIN_REFRESH_S
        self.t = reply.get("t")

    def observe(self, reply: dict[str, Any]) -> float:
        """The next interval (wall time, s) after this refresh's reply."""
        t = reply.get("t")
        if t is None or self.t is None:     # a daemon that does not say its clock: a third of the timeout
            self.interval_s = self.timeout_s / 3.0
        else:
            passed_s = t - self.t
            scale = 2.0 if passed_s <= 0 else min(2.0, self.timeout_s / 4.0 / passed_s)
            self.interval_s = min(self.timeout_s / 3.0, max(JOG_MIN_REFRESH_S, self.interval_s * scale))
        self.t = t
        return self.interval_s


def finite_float(text: str) -> float:
    """argparse type: a finite number (refuses nan, inf and overflowing literals such as 1e999)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    try:
        return finite_metres(value)
    except TargetError:
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}") from None


def deflection(text: str) -> float:
    """argparse type: a fraction −1 … 1 of an axis's rated speed."""
    value = finite_float(text)
    if not -1.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"a deflection is a fraction −1 … 1 of the rated speed: {text!r}")
    return value


def _whole(text: str) -> int:
    """argparse type: a whole number ≥ 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1: {text!r}")
    return value


def positive_float(text: str) -> float:
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive: {text!r}")
    return value


def socket_path(args: argparse.Namespace) -> str:
    return default_socket(args.socket)


def _axes(status: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Per axis its position, target, swing and force, from a status reply (a one-axis daemon's: the trolley)."""
    if "axes" in status:
        return status["axes"]
    return {"trolley": {"position_m": status.get("trolley_position_m"), "target_m": status.get("target_m"),
                        "swing_angle_deg": status.get("swing_angle_deg"), "force_n": status.get("force_n")}}


def wait_settled(client: ControlClient, targets: dict[str, float], timeout_s: float, out: TextIO) -> int:
    """Poll status until the move to `targets` (axis → m) settled by the daemon's settle rule (0), failed or
    ran out of time."""
    try:
        return _wait_settled(client, targets, timeout_s, out)
    except KeyboardInterrupt:
        print("cranegw: stopped waiting: the move goes on; `cranegw stop` stops it", file=sys.stderr)
        return ExitCode.INTERRUPTED


def _wait_settled(client: ControlClient, targets: dict[str, float], timeout_s: float, out: TextIO) -> int:
    deadline = time.monotonic() + timeout_s
    wanted = ", ".join(f"{x:g}" for x in targets.values()) + " m"
    status: dict[str, Any] = {}
    while True:
        status = client.request("status")
        state = status.get("state")
        if state == "FAULT":
            print(f"cranegw: fault during the move: {status.get('fault')}", file=sys.stderr)
            return ExitCode.FAILED
        axes = _axes(status)
        moved_to = [axes.get(name, {}).get("target_m") for name in targets]
        if state == "DISABLED" or any(m is None or abs(m - x) > 1e-9 for m, x in zip(moved_to, targets.values(),
                                                                                     strict=True)):
            print(f"cranegw: the move to {wanted} was superseded (now {state}, target "
                  f"{', '.join(_fmt(m, '.4f', ' m') for m in moved_to)})", file=sys.stderr)
            return ExitCode.FAILED
        where = ", ".join(_fmt(a.get("position_m"), ".4f", " m") for a in axes.values())
        swing = ", ".join(_fmt(a.get("swing_angle_deg"), ".3f", "°") for a in axes.values())
        if state == "HOLDING" and status.get("settled"):
            print(f"settled at {where}, swing {swing}", file=out)
            return ExitCode.OK
        if time.monotonic() >= deadline:
            print(f"cranegw: not settled within {timeout_s:g} s: {state}, at {where}, swing {swing}",
                  file=sys.stderr)
            return ExitCode.TIMEOUT
        time.sleep(WAIT_POLL_S)


def _fmt(value: Any, spec: str, unit: str = "") -> str:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        return "—"
    return f"{value:{spec}}{unit}"


def format_status(status: dict[str, Any]) -> str:
    """The human-readable status: one quantity per line (per axis on a two-axis crane)."""
    ticks = status.get("tick_stats") or {}
    axes = _axes(status)
    rows = (("position", "position_m", ".4f", " m"), ("target", "target_m", ".4f", " m"),
            ("swing", "swing_angle_deg", "+.3f", "°"), ("force", "force_n", "+.2f", " N"))
    lines = [f"state      {status.get('state')}"]
    if len(axes) > 1:
        lines.append("           " + "".join(f"{name:>14s}" for name in axes))
        lines += [f"{label:10s} " + "".join(f"{_fmt(a.get(key), spec, unit):>14s}" for a in axes.values())
                  for label, key, spec, unit in rows]
    else:
        (a,) = axes.values()
        lines += [f"{label:10s} {_fmt(a.get(key), spec, unit)}" for label, key, spec, unit in rows]
    lines += [
        f"fault      {status.get('fault') or '—'}",
        f"planner    {status.get('planner', '—')}",
        f"ticks      {status.get('ticks', '—')} (missed {status.get('missed_ticks', '—')}); lateness p50 "
        f"{_fmt(ticks.get('lateness_p50_ms'), '.3f')}, p99 {_fmt(ticks.get('lateness_p99_ms'), '.3f')}, max "
        f"{_fmt(ticks.get('lateness_max_ms'), '.3f', ' ms')} over the run",
        f"frames     rejected {status.get('frames_rejected', '—')}",
    ]
    cycle = status.get("cycle") or {}
    if cycle.get("state"):
        lines.append(f"cycle      {_cycle_line(cycle)}")
    if "log" in status:
        lines.append(f"log        {_log_line(status['log'])}")
    if "opcua" in status:
        server = status["opcua"]
        lines.append(f"opcua      {server['endpoint']} " + (f"serving, {server['dropped']} snapshots dropped"
                                                             if server["running"] else
                                                             f"DOWN (exit status {server['exit_status']})"))
    for node_id, node in (status.get("canopen") or {}).items():
        drive = f", {node['cia402']}" if node.get("cia402") else ""
        boot = "" if node.get("boot") == "done" else f", boot {node.get('boot')}"
        lines.append(f"node {node_id:>3}   {node.get('name')}: {node.get('nmt') or '—'}{drive}{boot}")
    return "\n".join(lines)


def _cycle_line(cycle: dict[str, Any]) -> str:
    """The cycle: its state, round and active entry, and how many entries were reached and skipped."""
    entries = cycle["entries"]
    counts = {state: sum(e["state"] == state for e in entries) for state in ("reached", "skipped")}
    line = f"{cycle['name']} {cycle['state']}, round {cycle['round']}/{cycle['repeat']}"
    if cycle.get("active"):
        active = entries[cycle["active"] - 1]
        line += f", entry {active['index']} ({active['name']}) {cycle['phase']}"
    elif cycle.get("reason"):
        line += f": {cycle['reason']}"
    return line + f"; {counts['reached']} reached, {counts['skipped']} skipped of {len(entries)}"


def _log_line(log: dict[str, Any]) -> str:
    """The MCAP log: the file being written, or why logging stopped and what it lost; past outages."""
    if log["writing"]:
        line = f"writing {log.get('file') or '—'}"
    else:
        line = (f"STOPPED {log['stopped_s']:.1f} s ago: {log['reason']}; {log['lost']} messages lost so far, "
                f"next retry in {log['next_retry_s']:.1f} s")
    if log.get("outages"):
        line += f" ({log['outages']} outages, {log['lost_total']} messages lost in all)"
    return line


def _report(reply: dict[str, Any], out: TextIO) -> int:
    if reply["ok"]:
        print(reply.get("message", "ok"), file=out)
        return ExitCode.OK
    print(f"cranegw: refused: {reply.get('error')}", file=sys.stderr)
    return ExitCode.REFUSED


def _connect(args: argparse.Namespace) -> ControlClient:
    return ControlClient(socket_path(args))


def _with_daemon(run: Any) -> Any:
    """Maps the ways of not reaching the daemon to their exit codes and messages."""

    def command(args: argparse.Namespace) -> int:
        try:
            return run(args)
        except NoDaemon as exc:
            print(f"cranegw: {exc}", file=sys.stderr)
            return ExitCode.NO_DAEMON
        except PermissionError as exc:
            print(f"cranegw: refused: {socket_path(args)}: {exc.strerror} (root or the daemon's "
                  "daemon.socket_group only)", file=sys.stderr)
            return ExitCode.REFUSED
        except KeyboardInterrupt:
            print(f"cranegw: {args.command}: interrupted (Ctrl-C)", file=sys.stderr)
            return ExitCode.INTERRUPTED

    return command


@_with_daemon
def _cmd_move(args: argparse.Namespace) -> int:
    with _connect(args) as client:
        names = list(_axes(client.request("status")))
        if len(args.target) != len(names):
            print(f"cranegw: the crane has the axes {', '.join(names)}: give one target each", file=sys.stderr)
            return ExitCode.USAGE
        targets = dict(zip(names, args.target, strict=True))
        reply = client.request("move", move_target(names, args.target, args.hoist or ()))
        code = _report(reply, sys.stdout)
        if code != ExitCode.OK or not args.wait:
            return code
        return wait_settled(client, targets, args.timeout, sys.stdout)


def _jog_target(names: list[str], deflections: list[float], hoist: float | None = None) -> Any:
    """The jog request's target: a number for a one-axis crane, else axis → fraction (axes not given: 0); with
    a hoist deflection a mapping that names it."""
    if len(names) == 1 and hoist is None:
        return deflections[0] if deflections else 0.0
    named: dict[str, float] = {name: value for name, value in zip(names, deflections, strict=False)}
    if hoist is not None:
        named["hoist"] = hoist
    return named


def _jog_keys(client: ControlClient, names: list[str], speed: float) -> int:
    from cranegw.cli.keys import run_keys

    failures: list[str] = []
    first = client.request("jog", _jog_target(names, [0.0] * len(names)))
    if not first["ok"]:
        return _report(first, sys.stdout)
    pacer = JogPacer(first)

    def send(deflections: tuple[float, ...]) -> None:
        reply = client.request("jog", _jog_target(names, list(deflections)))
        if not reply["ok"]:
            failures.append(reply.get("error", ""))
        pacer.observe(reply)

    with contextlib.suppress(KeyboardInterrupt):
        run_keys(names, speed, lambda: pacer.interval_s, send)
    code = _report(client.request("jog", _jog_target(names, [0.0] * len(names))), sys.stdout)
    if failures:
        print(f"cranegw: refused: {failures[-1]}", file=sys.stderr)
        return ExitCode.REFUSED
    return code


@_with_daemon
def _cmd_jog(args: argparse.Namespace) -> int:
    """Drive at the given deflections for as long as this runs (or `--for` seconds), refreshing the command more
    than three times per deadman timeout of the daemon's time (`JogPacer`); on the way out a zero deflection
    starts the anti-sway stop at once (killed, the daemon's deadman does the same once the refreshes stop)."""
    if bool(args.deflection or args.hoist is not None) == args.keys:
        print("cranegw: jog takes the deflections (and --hoist), or --keys", file=sys.stderr)
        return ExitCode.USAGE
    with _connect(args) as client:
        names = list(_axes(client.request("status")))
        if args.keys:
            return _jog_keys(client, names, args.speed)
        if len(args.deflection) > len(names):
            print(f"cranegw: the crane has the axes {', '.join(names)}: at most one deflection each", file=sys.stderr)
            return ExitCode.USAGE
        target = _jog_target(names, args.deflection, args.hoist)
        reply = client.request("jog", target)
        code = _report(reply, sys.stdout)
        if code != ExitCode.OK:
            return code
        pacer = JogPacer(reply)
        refresh_s = pacer.interval_s
        deadline = None if args.seconds is None else time.monotonic() + args.seconds
        try:
            while deadline is None or time.monotonic() < deadline:
                time.sleep(refresh_s if deadline is None else max(0.0, min(refresh_s, deadline - time.monotonic())))
                reply = client.request("jog", target)
                if not reply["ok"]:
                    return _report(reply, sys.stdout)
                refresh_s = pacer.observe(reply)
        except KeyboardInterrupt:
            pass
        zero = _jog_target(names, [0.0] * len(names), None if args.hoist is None else 0.0)
        return _report(client.request("jog", zero), sys.stdout)


@_with_daemon
def _cmd_bypass(args: argparse.Namespace) -> int:
    if args.off and args.reason:
        print("cranegw: --off takes no REASON", file=sys.stderr)
        return ExitCode.USAGE
    if not args.off and not args.reason:
        print("cranegw: bypass needs a REASON, or --off", file=sys.stderr)
        return ExitCode.USAGE
    with _connect(args) as client:
        return _report(client.request("bypass", None if args.off else " ".join(args.reason)), sys.stdout)


@_with_daemon
def _cmd_limit(args: argparse.Namespace) -> int:
    if args.off == (args.speed is not None):
        print("cranegw: limit needs a SPEED_M_S, or --off", file=sys.stderr)
        return ExitCode.USAGE
    with _connect(args) as client:
        return _report(client.request("limit", args.speed), sys.stdout)


@_with_daemon
def _cmd_commission(args: argparse.Namespace) -> int:
    from cranegw.cli.commission import cmd_commission

    with _connect(args) as client:
        return cmd_commission(args, client)


@_with_daemon
def _cmd_cycle(args: argparse.Namespace) -> int:
    """Read and check the cycle file against the daemon's crane (its axes, its hoist), then send its content: the
    daemon checks it against the limits and the zones and starts it, or refuses it whole."""
    from cranegw.config.cycle import cycle_from_mapping, read_cycle_file
    from cranegw.control.server import MAX_REQUEST_BYTES
    from cranegw.control.wire import encode_request

    data = read_cycle_file(args.file)
    with _connect(args) as client:
        status = client.request("status")
        names = list(_axes(status))
        cycle = cycle_from_mapping(data, names, "hoist" in status, args.file, args.repeat)
        target = cycle.as_request(names)
        size = len(encode_request("cycle", target))
        if size > MAX_REQUEST_BYTES:
            print(f"cranegw: {args.file}: the cycle is {size} bytes as a request, the control socket takes at most "
                  f"{MAX_REQUEST_BYTES}: shorter names or fewer entries", file=sys.stderr)
            return ExitCode.USAGE
        code = _report(client.request("cycle", target), sys.stdout)
        if code != ExitCode.OK or not args.wait:
            return code
        return wait_cycle(client, cycle.name, args.timeout, sys.stdout)


def wait_cycle(client: ControlClient, name: str, timeout_s: float, out: TextIO) -> int:
    """Poll status until the cycle `name` is over: done (0), stopped, ended or superseded (1), or out of time (4)."""
    deadline = time.monotonic() + timeout_s
    try:
        while True:
            cycle = client.request("status").get("cycle") or {}
            if cycle.get("name") != name:
                print(f"cranegw: the cycle {name} was superseded by {cycle.get('name')}", file=sys.stderr)
                return ExitCode.FAILED
            if cycle.get("state") != "running":
                for entry in cycle.get("entries", ()):
                    reason = f": {entry['reason']}" if entry.get("reason") else ""
                    print(f"  {entry['index']:>2} {entry['name']:{20}s} {entry['state']}{reason}", file=out)
                if cycle.get("state") == "done":
                    print(f"cycle {name} done: {cycle.get('round')} round(s)", file=out)
                    return ExitCode.OK
                print(f"cranegw: cycle {name} {cycle.get('state')}: {cycle.get('reason')}", file=sys.stderr)
                return ExitCode.FAILED
            if time.monotonic() >= deadline:
                print(f"cranegw: cycle {name} not done within {timeout_s:g} s: round {cycle.get('round')}, entry "
                      f"{cycle.get('active')} {cycle.get('phase')}", file=sys.stderr)
                return ExitCode.TIMEOUT
            time.sleep(WAIT_POLL_S)
    except KeyboardInterrupt:
        print("cranegw: stopped waiting: the cycle goes on; `cranegw stop` stops it", file=sys.stderr)
        return ExitCode.INTERRUPTED


@_with_daemon
def _cmd_zone(args: argparse.Namespace) -> int:
    if args.action == "list":
        with _connect(args) as client:
            reply = client.request("zone", {"action": "list"})
            if not reply["ok"]:
                return _report(reply, sys.stdout)
            if args.json:
                print(json.dumps(reply))
                return ExitCode.OK
            for zone in reply["zones"]:
                y = f" y {zone['y_m'][0]:g} … {zone['y_m'][1]:g} m" if zone.get("y_m") else ""
                print(f"{zone['name']:20s} {'fixed' if zone['fixed'] else 'variable':8s} x {zone['x_m'][0]:g} … "
                      f"{zone['x_m'][1]:g} m{y}, top {zone['top_m']:g} m, margin {zone['margin_m']:g} m")
            return ExitCode.OK
    if args.action == "remove":
        request: dict[str, Any] = {"action": "remove", "name": args.name}
    else:
        zone: dict[str, Any] = {"name": args.name, "x_m": args.x, "top_m": args.top, "margin_m": args.margin}
        if args.y is not None:
            zone["y_m"] = args.y
        request = {"action": "add", "zone": zone}
    with _connect(args) as client:
        return _report(client.request("zone", request), sys.stdout)


@_with_daemon
def _cmd_simple(args: argparse.Namespace) -> int:
    with _connect(args) as client:
        reply = client.request(args.command)
        if args.command == "enable":
            reply = wait_booted(client, reply)
        code = _report(reply, sys.stdout)
        if args.command == "enable" and code == ExitCode.OK:
            return wait_enabled(client, sys.stdout)
        if args.command == "reset" and code == ExitCode.OK and reply.get("fault_reset_pending"):
            return wait_reset(client, reply["fault_reset_pending"], sys.stdout)
        return code


def wait_booted(client: ControlClient, reply: dict[str, Any]) -> dict[str, Any]:
    """While enabling is refused only because a node is still booting, say why and ask again (up to
    BOOT_WAIT_S): a slow or late node is booted when its boot-up comes."""
    deadline = time.monotonic() + BOOT_WAIT_S
    said = None
    while not reply["ok"] and reply.get("booting") and time.monotonic() < deadline:
        if reply.get("error") != said:
            said = reply.get("error")
            print(f"cranegw: waiting: {said}", file=sys.stderr)
        time.sleep(BOOT_POLL_S)
        reply = client.request("enable")
    return reply


def wait_reset(client: ControlClient, pending: list[str], out: TextIO) -> int:
    """While the drives a fault reset went to have not confirmed it (CiA 402: the statusword leaving Fault),
    wait, so that `reset` answers once they have, or says that they did not."""
    deadline = time.monotonic() + ENABLE_WAIT_S
    while (status := client.request("status")).get("fault_reset_pending") and status.get("state") != "FAULT" and \
            time.monotonic() < deadline:
        time.sleep(WAIT_POLL_S)
    if status.get("state") == "FAULT":
        print(f"cranegw: the fault reset was not confirmed: {status.get('fault')}", file=sys.stderr)
        return ExitCode.FAILED
    if status.get("fault_reset_pending"):
        print(f"cranegw: no confirmation of the fault reset within {ENABLE_WAIT_S:g} s", file=sys.stderr)
        return ExitCode.TIMEOUT
    print(f"fault reset confirmed by {', '.join(pending)}", file=out)
    return ExitCode.OK


def wait_enabled(client: ControlClient, out: TextIO) -> int:
    """While the drive confirms enabling (ENABLING: the CiA 402 handshake), wait for HOLDING or a fault, so that
    `cranegw enable && cranegw move …` works on every protocol."""
    deadline = time.monotonic() + ENABLE_WAIT_S
    while (status := client.request("status")).get("state") == "ENABLING" and time.monotonic() < deadline:
        time.sleep(WAIT_POLL_S)
    state = status.get("state")
    if state == "FAULT":
        print(f"cranegw: fault while enabling: {status.get('fault')}", file=sys.stderr)
        return ExitCode.FAILED
    if state == "ENABLING":
        print(f"cranegw: the drive did not confirm enabling within {ENABLE_WAIT_S:g} s", file=sys.stderr)
        return ExitCode.TIMEOUT
    return ExitCode.OK


@_with_daemon
def _cmd_status(args: argparse.Namespace) -> int:
    with _connect(args) as client:
        if not args.watch:
            reply = client.request("status")
            print(json.dumps(reply) if args.json else format_status(reply))
            return ExitCode.OK if reply["ok"] else ExitCode.REFUSED
        clear = "\x1b[H\x1b[2J" if sys.stdout.isatty() else "\n"    # piped: one screen after another
        try:
            while True:
                reply = client.request("status")
                if args.json:
                    print(json.dumps(reply), flush=True)
                else:
                    sys.stdout.write(clear + format_status(reply) + f"\n\n{socket_path(args)}  "
                                     f"{time.strftime('%H:%M:%S')}  (Ctrl-C ends)\n")
                    sys.stdout.flush()
                time.sleep(WATCH_REFRESH_S)
        except KeyboardInterrupt:
            return ExitCode.OK


def _cmd_config_check(args: argparse.Namespace) -> int:
    """Problems (exit 2) and warnings (printed; exit 0 if there are no problems, saying `FILE: ok`)."""
    from cranegw.config import ConfigError, load_config
    from cranegw.control.server import resolve_group
    from cranegw.core.physics import model_range_problems
    from cranegw.core.planner import make_planner
    from cranegw.protocol import protocol_class

    warnings: list[str] = []
    try:
        cfg = load_config(args.file)
    except ConfigError as exc:
        problems = exc.problems
    else:
        problems = [f"{args.file}: {p}" for p in protocol_class(cfg.protocol).config_problems(cfg)]
        for check in (lambda: make_planner(cfg),     # a min-time jerk profile that does not end at rest at its move
                      lambda: resolve_group(cfg.daemon.socket_group)):   # as `run` resolves it
            try:
                check()
            except ValueError as exc:
                problems.append(f"{args.file}: {exc}")
        warnings = [f"{args.file}: warning: {w}" for w in model_range_problems(cfg)]
    for line in problems + warnings:
        print(line)
    if problems:
        return ExitCode.USAGE
    print(f"{args.file}: ok" + (f" ({len(warnings)} warning(s))" if warnings else ""))
    return ExitCode.OK


def add_operator_commands(sub: argparse._SubParsersAction) -> None:
    """The operator commands and `config check`, added to cranegw's subcommands."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--socket", metavar="PATH",
                        help="control socket (default: $CRANEGW_SOCKET, else /run/cranegw/cranegw.sock)")
    # an action's own --socket (`zone list --socket P`) must not reset the command's (`zone --socket P list`)
    action_common = argparse.ArgumentParser(add_help=False)
    action_common.add_argument("--socket", metavar="PATH", default=argparse.SUPPRESS,
                               help="control socket (default: $CRANEGW_SOCKET, else /run/cranegw/cranegw.sock)")
    for command in COMMANDS.values():
        parser = sub.add_parser(command.name, parents=[common], help=command.help)
        if command.name == "move":
            parser.add_argument("target", metavar="TARGET_M", type=finite_float, nargs="+",
                                help="target position of each axis, m (two on a two-axis crane: trolley, bridge)")
            parser.add_argument("--hoist", type=finite_float, nargs="+", metavar="L",
                                help="rope target(s) of the same move, m: L, or L1 L2 (lift or lower to L1 at once, "
                                     "reach L2 as the travel ends); a daemon whose crane has a hoist drive")
            parser.add_argument("--wait", action="store_true",
                                help="return once settled (exit 0), fault (1), timeout (4)")
            parser.add_argument("--timeout", type=positive_float, default=60.0, metavar="S",
                                help="for --wait, s (60)")
            parser.set_defaults(func=_cmd_move)
        elif command.name == "jog":
            parser.add_argument("deflection", metavar="DEFLECTION", type=deflection, nargs="*",
                                help="speed of each axis as a fraction −1 … 1 of its rated speed (trolley, then "
                                     "bridge on a two-axis crane; an axis left out stands still)")
            parser.add_argument("--for", dest="seconds", type=positive_float, metavar="S",
                                help="release after S seconds (default: until Ctrl-C)")
            parser.add_argument("--hoist", type=deflection, metavar="H",
                                help="the hoist's deflection, a fraction −1 … 1 of hoist.rated_speed_m_s (positive "
                                     "pays out: lowers); a daemon whose crane has a hoist drive")
            parser.add_argument("--keys", action="store_true",
                                help="an interactive terminal: arrow keys drive while held (→ ← trolley, ↑ ↓ "
                                     "bridge), space stops, q quits")
            parser.add_argument("--speed", type=deflection, default=0.5, metavar="F",
                                help="--keys: the deflection a held key gives (0.5)")
            parser.set_defaults(func=_cmd_jog)
        elif command.name == "bypass":
            parser.add_argument("reason", metavar="REASON", nargs="*",
                                help="why the anti-sway is bypassed (logged), e.g. swing sensor failed")
            parser.add_argument("--off", action="store_true", help="the anti-sway back on")
            parser.set_defaults(func=_cmd_bypass)
        elif command.name == "limit":
            parser.add_argument("speed", metavar="SPEED_M_S", type=positive_float, nargs="?",
                                help="the travel's speed limit, m/s")
            parser.add_argument("--off", action="store_true", help="lift the speed limit")
            parser.set_defaults(func=_cmd_limit)
        elif command.name == "commission":
            parser.add_argument("--range", type=finite_float, nargs=2, metavar=("A", "B"),
                                help="every motion stays within A … B, m (default: the trolley's position ± 0.5 m)")
            parser.add_argument("--speed-cap", type=positive_float, default=0.8, metavar="F",
                                help="top speed as a fraction of limits.rated_speed_m_s (0.8)")
            parser.add_argument("--yes", action="store_true", help="start without asking")
            parser.add_argument("--out", metavar="DIR", default="./cranegw-commission",
                                help="where crane.yaml and report.md go (./cranegw-commission)")
            parser.add_argument("--config", metavar="FILE",
                                help="the daemon's config file: crane.yaml is it with the identified keys changed "
                                     "(default: the built-in defaults)")
            parser.add_argument("--validate", metavar="FILE",
                                help="instead of commissioning: the validation move on a daemon restarted with FILE "
                                     "(the written crane.yaml), its Table-I indices against `cranegw simulate`'s "
                                     "prediction for FILE (needs --to)")
            parser.add_argument("--to", type=finite_float, metavar="X", help="--validate: the move's target, m")
            parser.set_defaults(func=_cmd_commission)
        elif command.name == "cycle":
            parser.add_argument("file", metavar="FILE", help="the cycle file (YAML, docs/CYCLES.md), read here: the "
                                                             "daemon gets its content")
            parser.add_argument("--repeat", type=_whole, metavar="N", help="run it N times (overrides the file's)")
            parser.add_argument("--wait", action="store_true",
                                help="return once the cycle is over: done (exit 0), stopped or ended (1), timeout (4)")
            parser.add_argument("--timeout", type=positive_float, default=3600.0, metavar="S",
                                help="for --wait, s (3600)")
            parser.set_defaults(func=_cmd_cycle)
        elif command.name == "zone":
            actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
            add = actions.add_parser("add", parents=[action_common],
                                     help="add a variable no-go zone (a box from the floor)")
            add.add_argument("name", metavar="NAME")
            add.add_argument("--x", type=finite_float, nargs=2, required=True, metavar=("MIN", "MAX"),
                             help="its extent along the trolley axis, m")
            add.add_argument("--y", type=finite_float, nargs=2, metavar=("MIN", "MAX"),
                             help="its extent along the bridge axis, m (a two-axis crane; default: every y)")
            add.add_argument("--top", type=finite_float, required=True, metavar="H",
                             help="its top, m above the floor")
            add.add_argument("--margin", type=finite_float, required=True, metavar="M",
                             help="the clearance the load keeps from it, m (covers the load's own size)")
            remove = actions.add_parser("remove", parents=[action_common], help="remove a variable zone")
            remove.add_argument("name", metavar="NAME")
            listing = actions.add_parser("list", parents=[action_common], help="the zones in force, fixed and variable")
            listing.add_argument("--json", action="store_true", help="the reply as one JSON object")
            parser.set_defaults(func=_cmd_zone)
        elif command.name == "status":
            parser.add_argument("--json", action="store_true", help="one JSON object (with --watch: one per line)")
            parser.add_argument("--watch", action="store_true", help="refresh a few times a second until Ctrl-C")
            parser.set_defaults(func=_cmd_status)
        else:
            parser.set_defaults(func=_cmd_simple)

    config = sub.add_parser("config", help="configuration tools")
    config_sub = config.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    check = config_sub.add_parser("check", help="validate a config and its frame mapping; print every problem")
    check.add_argument("file", metavar="FILE", help="YAML config")
    check.set_defaults(func=_cmd_config_check)
