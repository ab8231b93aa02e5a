"""`cranegw jog` as the installed entry point against a running daemon (issue 24): it moves the crane while it
refreshes, and the crane stops when the refreshes stop (released, or the jog process killed)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from cranegw.cli.exitcodes import ExitCode
from cranegw.config import Config, with_overrides
from devtools.harness import RunningDaemon

CRANEGW = str(Path(sys.executable).parent / "cranegw")
# lockstep paced to real time at most: the deadman counts the daemon's time, the refreshes come in real time
# (a loaded machine only slows the crane's clock, which makes the refreshes come sooner in its time)
CFG = with_overrides(Config(), manual={"command_timeout_s": 0.5})


@pytest.fixture
def daemon(tmp_path: Path) -> Iterator[RunningDaemon]:
    with RunningDaemon(tmp_path / "cranegw.sock", CFG, tick_source="lockstep", lockstep_speed=1.0) as d:
        d.enable()
        yield d


def _gateway(d: RunningDaemon, what: str):
    return d.call(lambda: getattr(d.daemon.gateway, what))


def _position(d: RunningDaemon) -> float:
    return d.call(lambda: d.daemon.gateway.inputs["encoder"].values["position_m"])


@pytest.mark.slow
def test_jog_for_moves_the_crane_and_it_stops_quiet_when_released(daemon):
    start = _position(daemon)
    result = subprocess.run([CRANEGW, "jog", "1.0", "--for", "2", "--socket", str(daemon.socket_path)],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == ExitCode.OK, result.stderr
    assert "jog trolley +1.00" in result.stdout
    daemon.wait_until(lambda: daemon.daemon.gateway.state.value == "HOLDING", 30.0, "the crane stops and settles")
    assert _position(daemon) - start > 0.1
    assert _gateway(daemon, "mode") == "MANUAL"


@pytest.mark.slow
def test_killed_jog_the_deadman_stops_the_crane(daemon):
    jog = subprocess.Popen([CRANEGW, "jog", "0.8", "--socket", str(daemon.socket_path)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        daemon.wait_until(lambda: daemon.daemon.gateway.law.planner.setpoints[0].reference_velocity > 0.2, 30.0,
                          "the crane runs at the jog's speed")
    finally:
        jog.send_signal(signal.SIGKILL)
        jog.wait(10)
    daemon.wait_until(lambda: daemon.daemon.gateway.state.value == "HOLDING", 30.0, "the deadman's controlled stop")
    lapses = [e for e in list(daemon.events) if e.kind == "mode" and e.message.startswith("deadman")]
    assert lapses and "not refreshed" in lapses[-1].message
    here = _position(daemon)
    time.sleep(0.5)
    assert _position(daemon) == pytest.approx(here, abs=1e-3)


@pytest.mark.parametrize("argv, code", [(["1.5"], ExitCode.USAGE), (["0.5", "0.5"], ExitCode.USAGE)])
def test_bad_jogs_exit_with_usage(daemon, argv, code):
    result = subprocess.run([CRANEGW, "jog", *argv, "--socket", str(daemon.socket_path)], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == code, result.stderr
    assert _gateway(daemon, "mode") == "SEMIAUTOMATIC"


def test_bypass_needs_a_reason_or_off_and_the_wire_takes_one_line_of_text(tmp_path):
    from cranegw.control.wire import RequestError, parse_request

    result = subprocess.run([CRANEGW, "bypass", "--socket", str(tmp_path / "none.sock")], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == ExitCode.USAGE and "needs a REASON, or --off" in result.stderr
    both = subprocess.run([CRANEGW, "bypass", "--off", "because", "--socket", str(tmp_path / "none.sock")],
                          capture_output=True, text=True, timeout=60)
    assert both.returncode == ExitCode.USAGE and both.stderr == "cranegw: --off takes no REASON\n"
    usage = subprocess.run([CRANEGW, "--help"], capture_output=True, text=True, timeout=60).stdout
    assert "without one" not in usage and "--off: back on" in " ".join(usage.split())
    assert parse_request(b'{"command": "bypass", "target": "swing sensor failed"}') == ("bypass",
                                                                                        "swing sensor failed")
    assert parse_request(b'{"command": "bypass", "target": null}') == ("bypass", None)
    for bad in (b'{"command": "bypass", "target": 3}', b'{"command": "bypass", "target": "  "}'):
        with pytest.raises(RequestError, match="needs its reason"):
            parse_request(bad)
    assert parse_request(b'{"command": "jog", "target": {"trolley": 0.5}}') == ("jog", {"trolley": 0.5})


@pytest.mark.slow
def test_bypass_over_the_socket_switches_the_mode(daemon):
    sock = str(daemon.socket_path)
    on = subprocess.run([CRANEGW, "bypass", "swing", "sensor", "failed", "--socket", sock], capture_output=True,
                        text=True, timeout=60)
    assert on.returncode == ExitCode.OK, on.stderr
    assert _gateway(daemon, "mode") == "BYPASS_ON" and _gateway(daemon, "bypass") == "swing sensor failed"
    off = subprocess.run([CRANEGW, "bypass", "--off", "--socket", sock], capture_output=True, text=True, timeout=60)
    assert off.returncode == ExitCode.OK and _gateway(daemon, "mode") == "SEMIAUTOMATIC"


def test_keys_a_held_arrow_drives_until_its_repeats_stop_space_stops_q_quits():
    from cranegw.cli.keys import KeyJog, split_keys

    assert split_keys(b"\x1b[C\x1b[Cq \x1b[5~") == [b"\x1b[C", b"\x1b[C", b"q", b" ", b"\x1b[5~"]
    jog = KeyJog(("trolley", "bridge"), 0.5, release_s=0.7)
    jog.press(b"\x1b[C", 0.0)
    jog.press(b"\x1b[B", 0.1)
    assert jog.deflections(0.5) == (0.5, -0.5)
    jog.press(b"\x1b[C", 0.6)                       # the trolley's key repeats, the bridge's does not
    assert jog.deflections(1.0) == (0.5, 0.0)
    assert jog.deflections(1.31) == (0.0, 0.0)      # released: no repeat for 0.7 s
    jog.press(b"\x1b[D", 2.0)
    jog.press(b" ", 2.1)
    assert jog.deflections(2.1) == (0.0, 0.0) and jog.note == "stop"
    jog.press(b"\x1b[6~", 2.2)
    assert "hoist" in jog.note
    one = KeyJog(("trolley",), 0.5)
    one.press(b"\x1b[A", 0.0)
    assert one.deflections(0.1) == (0.0,) and "no bridge" in one.note
    one.press(b"q", 0.2)
    assert one.quit


@pytest.mark.slow
def test_jog_keys_in_a_terminal_moves_the_crane_while_the_arrow_repeats(daemon):
    import os
    import pty

    pid, fd = pty.fork()
    if pid == 0:
        os.execv(CRANEGW, [CRANEGW, "jog", "--keys", "--speed", "1", "--socket", str(daemon.socket_path)])
    try:
        time.sleep(2.0)
        for _ in range(30):                                   # a held key: repeats every 50 ms
            os.write(fd, b"\x1b[C")
            time.sleep(0.05)
        moving = daemon.call(lambda: daemon.daemon.gateway.law.planner.setpoints[0].reference_velocity)
        daemon.wait_until(lambda: daemon.daemon.gateway.state.value == "HOLDING", 30.0, "released: it stops")
        os.write(fd, b"q")
        _, status = os.waitpid(pid, 0)
    finally:
        os.close(fd)
    assert moving > 0.1 and os.waitstatus_to_exitcode(status) == ExitCode.OK
    assert _gateway(daemon, "mode") == "MANUAL"


@pytest.fixture
def fast_daemon(tmp_path: Path) -> Iterator[RunningDaemon]:
    """Lockstep up to 5× real time, the deadman at its default 0.3 s of the daemon's time (60 ms of wall time)."""
    with RunningDaemon(tmp_path / "cranegw.sock", Config(), tick_source="lockstep", lockstep_speed=5.0) as d:
        d.enable()
        yield d


def _deadman_lapses(d: RunningDaemon) -> list[str]:
    return [e.message for e in list(d.events) if e.kind == "mode" and e.message.startswith("deadman")]


@pytest.mark.slow
def test_jog_refreshes_in_the_daemons_time_when_lockstep_runs_ahead_of_the_wall_clock(fast_daemon):
    start = _position(fast_daemon)
    result = subprocess.run([CRANEGW, "jog", "0.5", "--for", "1", "--socket", str(fast_daemon.socket_path)],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == ExitCode.OK, result.stderr
    assert _deadman_lapses(fast_daemon) == []
    assert _position(fast_daemon) - start > 0.05
    jog = subprocess.Popen([CRANEGW, "jog", "0.8", "--socket", str(fast_daemon.socket_path)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        fast_daemon.wait_until(lambda: fast_daemon.daemon.gateway.law.planner.setpoints[0].reference_velocity > 0.2,
                               30.0, "the crane runs at the jog's speed")
    finally:
        jog.send_signal(signal.SIGKILL)
        jog.wait(10)
    fast_daemon.wait_until(lambda: fast_daemon.daemon.gateway.state.value == "HOLDING", 30.0,
                           "the deadman's controlled stop")
    lapses = _deadman_lapses(fast_daemon)
    assert len(lapses) == 1 and "not refreshed" in lapses[0]
