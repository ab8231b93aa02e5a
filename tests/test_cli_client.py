"""The operator CLI against a real daemon: exit codes, status views, config check, and `cranegw run` as a
service (sd_notify READY/WATCHDOG, SIGTERM mid-move → at rest, log finished, exit 0)."""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from mcap.reader import make_reader

from cranegw.cli.exitcodes import ExitCode
from cranegw.cli.main import main as cli_main
from cranegw.config import Config, with_overrides
from cranegw.control.client import ControlClient, NoDaemon
from cranegw.io.hub import running_hub
from cranegw.log.daemonlog import EVENT_TOPIC, TICK_TOPIC
from cranegw.log.reader import read_messages
from devtools.harness import RunningDaemon

VENV_BIN = Path(sys.executable).parent
CRANEGW = str(VENV_BIN / "cranegw")
REPO = Path(__file__).resolve().parent.parent
MCAP_MAGIC = b"\x89MCAP0\r\n"


def run_cli(*argv: str) -> tuple[int, str, str]:
    """`cranegw ARGV` in this process: (exit status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli_main(list(argv))
        except SystemExit as exc:       # argparse refusing the arguments
            code = exc.code
    return code, out.getvalue(), err.getvalue()


@pytest.fixture
def sock_path(tmp_path: Path) -> Path:
    return tmp_path / "cranegw.sock"


@pytest.fixture
def lockstep(sock_path: Path) -> Iterator[RunningDaemon]:
    """A daemon whose ticks follow the simulated drive's frames: moves take a fraction of their real time."""
    with RunningDaemon(sock_path, tick_source="lockstep") as d:
        d.wait_until(lambda: all(slot.received_at is not None for slot in d.daemon.gateway.inputs.values()), 20.0,
                     "sensor and drive status frames")
        yield d


@pytest.fixture
def slow_lockstep(sock_path: Path) -> Iterator[RunningDaemon]:
    """Lockstep with a reference 20× gentler (ka/20): a 1.5 m move takes minutes of crane time, so a test
    can act while it is under way however fast lockstep runs on the machine at hand."""
    cfg = with_overrides(Config(), planner={"reference.k1_per_s": 0.06, "reference.k2_per_m": 0.024})
    with RunningDaemon(sock_path, cfg, tick_source="lockstep") as d:
        d.wait_until(lambda: all(slot.received_at is not None for slot in d.daemon.gateway.inputs.values()), 20.0,
                     "sensor and drive status frames")
        yield d


def commands_received(d: RunningDaemon) -> list[str]:
    return [e.data["command"] for e in list(d.events) if e.kind == "command"]


# ---- exit codes ------------------------------------------------------------------------------------

def test_move_wait_settles_with_exit_0(lockstep, sock_path):
    assert run_cli("enable", "--socket", str(sock_path))[0] == ExitCode.OK
    code, out, err = run_cli("move", "0.3", "--wait", "--timeout", "60", "--socket", str(sock_path))
    assert code == ExitCode.OK, err
    settled_at = float(out.split("settled at ")[1].split()[0])
    assert abs(settled_at - 0.3) <= Config().planner.settle_tolerance_m
    status = lockstep.call(lambda: lockstep.daemon.request("status"))
    assert status["state"] == "HOLDING"
    assert abs(status["trolley_position_m"] - 0.3) <= Config().planner.settle_tolerance_m
    assert abs(status["swing_angle_deg"]) <= 0.5


def test_refusals_exit_3(lockstep, sock_path):
    s = ("--socket", str(sock_path))
    code, _, err = run_cli("move", "0.5", *s)
    assert code == ExitCode.REFUSED and "enable first" in err          # still DISABLED
    assert run_cli("stop", *s)[0] == ExitCode.REFUSED
    lockstep.enable()
    code, _, err = run_cli("move", "2.5", *s)
    assert code == ExitCode.REFUSED and "outside the travel limits" in err
    code, _, err = run_cli("move", "-0.5", "--wait", *s)      # a negative target needs no "--"
    assert code == ExitCode.REFUSED and "outside the travel limits" in err
    assert run_cli("estop", *s)[0] == ExitCode.OK
    code, _, err = run_cli("enable", *s)
    assert code == ExitCode.REFUSED and "reset first" in err
    assert run_cli("move", "0.5", *s)[0] == ExitCode.REFUSED
    assert run_cli("reset", *s)[0] == ExitCode.OK
    assert run_cli("enable", *s)[0] == ExitCode.OK
    assert run_cli("disable", *s)[0] == ExitCode.OK
    assert lockstep.state() == "DISABLED"
    assert not any(e.kind == "target" for e in lockstep.events)


@pytest.mark.parametrize("target", ["nan", "NaN", "inf", "-inf", "1e999", "-1e999", "abc", "0x1", "", "1,5"])
def test_bad_targets_exit_2_and_send_nothing(lockstep, sock_path, target):
    code, _, err = run_cli("move", "--socket", str(sock_path), "--", target)
    assert code == ExitCode.USAGE
    assert "TARGET_M" in err
    assert "move" not in commands_received(lockstep)


def test_move_wait_times_out_with_exit_4(slow_lockstep, sock_path):
    slow_lockstep.enable()
    # slow_lockstep runs a move many times faster than real time (a 1.5 m move can settle within 0.2 s of wall
    # time on a quiet machine): a 1 ms timeout ends before the ~2000 ticks the move needs
    code, _, err = run_cli("move", "1.5", "--wait", "--timeout", "0.001", "--socket", str(sock_path))
    assert code == ExitCode.TIMEOUT
    assert "not settled within 0.001 s" in err


def test_a_fault_during_move_wait_exits_1(slow_lockstep, sock_path):
    slow_lockstep.enable()
    mover = subprocess.Popen([CRANEGW, "move", "1.5", "--wait", "--timeout", "120", "--socket", str(sock_path)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    slow_lockstep.wait_until(lambda: slow_lockstep.daemon.gateway.state.value == "MOVING", 30.0, "the move starts")
    assert run_cli("estop", "--socket", str(sock_path))[0] == ExitCode.OK
    _, err = mover.communicate(timeout=30)
    assert mover.returncode == ExitCode.FAILED
    assert "fault during the move: emergency stop" in err


def test_a_superseded_move_wait_exits_1(slow_lockstep, sock_path):
    slow_lockstep.enable()
    mover = subprocess.Popen([CRANEGW, "move", "1.5", "--wait", "--timeout", "120", "--socket", str(sock_path)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    slow_lockstep.wait_until(lambda: slow_lockstep.daemon.gateway.state.value == "MOVING", 30.0, "the move starts")
    assert run_cli("stop", "--socket", str(sock_path))[0] == ExitCode.OK
    _, err = mover.communicate(timeout=30)
    assert mover.returncode == ExitCode.FAILED
    assert "superseded" in err


def test_ctrl_c_during_move_wait_stops_the_waiting_not_the_move(slow_lockstep, sock_path):
    slow_lockstep.enable()
    mover = subprocess.Popen([CRANEGW, "move", "1.5", "--wait", "--timeout", "120", "--socket", str(sock_path)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_interruptible)
    slow_lockstep.wait_until(lambda: slow_lockstep.daemon.gateway.state.value == "MOVING", 30.0, "the move starts")
    time.sleep(0.5)                    # into the polling
    mover.send_signal(signal.SIGINT)
    _, err = mover.communicate(timeout=30)
    assert mover.returncode == ExitCode.INTERRUPTED == 130, err
    assert err == "cranegw: stopped waiting: the move goes on; `cranegw stop` stops it\n"
    assert slow_lockstep.daemon.gateway.state.value == "MOVING"


def test_run_on_a_socket_another_daemon_listens_on_names_it_once(lockstep, sock_path, tmp_path):
    out = subprocess.run([CRANEGW, "run", "--bus", "virtual:twice", "--socket", str(sock_path), "--log-dir",
                          str(tmp_path / "logs"), "--tick-source", "lockstep"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == ExitCode.UNAVAILABLE, out.stderr
    (line,) = [line for line in out.stderr.splitlines() if "another daemon" in line]
    assert line.count(str(sock_path)) == 1 and f"control socket {sock_path}: another daemon is listening" in line


def test_no_daemon_exits_5(tmp_path, monkeypatch):
    missing = tmp_path / "none.sock"
    assert run_cli("status", "--socket", str(missing))[0] == ExitCode.NO_DAEMON
    stale = tmp_path / "stale.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.bind(str(stale))              # a socket file nobody listens on (a crashed daemon's)
    code, _, err = run_cli("move", "0.5", "--wait", "--socket", str(stale))
    assert code == ExitCode.NO_DAEMON and "no daemon" in err
    monkeypatch.setenv("CRANEGW_SOCKET", str(missing))
    result = subprocess.run([CRANEGW, "enable"], capture_output=True, text=True, timeout=60)
    assert result.returncode == ExitCode.NO_DAEMON
    assert str(missing) in result.stderr


def test_a_daemon_that_does_not_answer_counts_as_absent(tmp_path):
    path = tmp_path / "mute.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as mute:
        mute.bind(str(path))
        mute.listen()
        client = ControlClient(str(path), timeout_s=0.2)
        with pytest.raises(NoDaemon, match="did not answer"):
            client.request("status")
        client.close()


def test_environment_selects_the_socket(lockstep, sock_path, monkeypatch):
    monkeypatch.setenv("CRANEGW_SOCKET", str(sock_path))
    result = subprocess.run([CRANEGW, "status", "--json"], capture_output=True, text=True, timeout=60)
    assert result.returncode == ExitCode.OK, result.stderr
    assert json.loads(result.stdout)["state"] == "DISABLED"


# ---- status ----------------------------------------------------------------------------------------

def test_status_json_and_text(lockstep, sock_path):
    code, out, _ = run_cli("status", "--json", "--socket", str(sock_path))
    assert code == ExitCode.OK
    status = json.loads(out)
    for key in ("state", "trolley_position_m", "swing_angle_deg", "target_m", "force_n", "fault", "tick_stats"):
        assert key in status
    assert status["state"] == "DISABLED" and status["force_n"] == 0.0
    code, out, _ = run_cli("status", "--socket", str(sock_path))
    assert code == ExitCode.OK
    assert out.splitlines()[0].split() == ["state", "DISABLED"]
    assert "position   0.0000 m" in out and "lateness" in out


def _interruptible() -> None:
    # as at a terminal: a shell's background job (CI started with `&`) inherits SIGINT ignored
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_status_watch_refreshes_until_ctrl_c(lockstep, sock_path):
    watch = subprocess.Popen([CRANEGW, "status", "--watch", "--json", "--socket", str(sock_path)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_interruptible)
    lines = [watch.stdout.readline() for _ in range(3)]
    watch.send_signal(signal.SIGINT)
    rest, err = watch.communicate(timeout=30)
    assert watch.returncode == ExitCode.OK, err
    ticks = [json.loads(line)["ticks"] for line in lines + rest.splitlines()]
    assert len(ticks) >= 3 and ticks == sorted(ticks) and ticks[-1] > ticks[0]


@pytest.mark.slow
def test_status_watch_terminal_view(lockstep, sock_path):
    watch = subprocess.Popen([CRANEGW, "status", "--watch", "--socket", str(sock_path)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_interruptible)
    time.sleep(4.0)    # interpreter start-up alone takes seconds on a loaded machine
    watch.send_signal(signal.SIGINT)
    out, err = watch.communicate(timeout=30)
    assert watch.returncode == ExitCode.OK, err
    assert "\x1b" not in out                      # piped: no screen clearing
    screens = out.split("\nstate      ")[1:]
    assert len(screens) >= 2 and all(screen.startswith("DISABLED") for screen in screens)
    import pty

    pid, fd = pty.fork()
    if pid == 0:
        os.execv(CRANEGW, [CRANEGW, "status", "--watch", "--socket", str(sock_path)])
    shown = b""
    try:
        deadline = time.monotonic() + 30
        while shown.count(b"\x1b[H\x1b[2J") < 2 and time.monotonic() < deadline:
            shown += os.read(fd, 4096)
        os.kill(pid, signal.SIGINT)
        _, status = os.waitpid(pid, 0)
    finally:
        os.close(fd)
    assert os.waitstatus_to_exitcode(status) == ExitCode.OK
    screens = shown.split(b"\x1b[H\x1b[2J")[1:]
    assert len(screens) >= 2 and all(screen.startswith(b"state      DISABLED") for screen in screens)


# ---- config check ----------------------------------------------------------------------------------

def test_config_check_says_ok_on_a_good_config():
    good = REPO / "config" / "paper.yaml"
    assert run_cli("config", "check", str(good)) == (0, f"{good}: ok\n", "")
    assert run_cli("config", "check", str(REPO / "tests" / "data" / "alt_crane.yaml"))[0] == 0


def test_config_check_prints_every_problem(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("crane:\n  mass: 3\nlimits:\n  travel_max_m: .nan\n  bogus: 1\nplanner:\n  kind: magic\n")
    code, out, _ = run_cli("config", "check", str(bad))
    assert code == ExitCode.USAGE
    problems = out.splitlines()
    assert len(problems) >= 4
    assert all(line.startswith(str(bad)) for line in problems)
    for word in ("crane.mass", "travel_max_m", "limits.bogus", "planner.kind"):
        assert any(word in line for line in problems), word


def test_config_check_prints_mapping_problems(tmp_path):
    alt = REPO / "tests" / "data" / "alt_crane.yaml"     # its encoder carries -100 … 100 m
    cfg = tmp_path / "far.yaml"
    cfg.write_text(alt.read_text().replace("dbc: alt_crane.dbc", f"dbc: {alt.parent / 'alt_crane.dbc'}")
                   + "limits:\n  travel_max_m: 500\ncontroller:\n  force_limit_n: 90000\n")
    code, out, _ = run_cli("config", "check", str(cfg))
    assert code == ExitCode.USAGE
    assert "frames.roles.encoder.signals.trolley_position_m" in out
    assert "frames.roles.command.signals.force_n" in out       # every problem, not just the first
    missing = tmp_path / "nodbc.yaml"
    missing.write_text("frames:\n  dbc: nowhere.dbc\n")
    code, out, _ = run_cli("config", "check", str(missing))
    assert code == ExitCode.USAGE and "nowhere.dbc" in out
    assert run_cli("config", "check", str(tmp_path / "absent.yaml"))[0] == ExitCode.USAGE


# ---- cranegw run as a service ----------------------------------------------------------------------

@contextlib.contextmanager
def _process(argv: list[str], **kwargs) -> Iterator[subprocess.Popen]:
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, **kwargs)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)


def _notifications(sock: socket.socket, until: float) -> Iterator[str]:
    while time.monotonic() < until:
        sock.settimeout(max(0.01, until - time.monotonic()))
        try:
            yield sock.recv(4096).decode()
        except TimeoutError:
            return


@pytest.mark.slow
def test_cranegw_run_as_a_service_notify_watchdog_and_sigterm_mid_move(tmp_path):
    # Three processes through a websocket hub on a shared, loaded machine (its vCPUs stall for up to 100 ms):
    # gateway and drive run in lockstep, so that no stall trips a real-time deadline; the service mechanics
    # (notify, watchdog from the control loop, SIGTERM, the log) are the same as with the timer.
    config = tmp_path / "crane.yaml"
    config.write_text("daemon:\n  tick_source: lockstep\n  encoder_timeout_periods: 20\n")
    sock_path, log_dir = tmp_path / "cranegw.sock", tmp_path / "logs"
    notify_path = tmp_path / "notify"
    env = {**os.environ, "NOTIFY_SOCKET": str(notify_path), "WATCHDOG_USEC": "1000000"}
    env.pop("WATCHDOG_PID", None)
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as notify, running_hub(30.0) as channel:
        bus = f"remote:{channel}"
        notify.bind(str(notify_path))
        with _process([sys.executable, "-m", "sim_drive", "--lockstep", "--config", str(config), "--bus", bus]), \
                _process([CRANEGW, "run", "--config", str(config), "--bus", bus, "--socket", str(sock_path),
                          "--log-dir", str(log_dir)], env=env) as daemon:
            messages = []
            for message in _notifications(notify, time.monotonic() + 60.0):
                messages.append(message)
                if message == "READY=1" or daemon.poll() is not None:
                    break
            assert "READY=1" in messages, (messages, daemon.poll(), daemon.stderr.read() if daemon.poll() else "")
            pings = [m for m in _notifications(notify, time.monotonic() + 2.5) if m == "WATCHDOG=1"]
            assert len(pings) >= 3, pings        # WatchdogSec=1 s: pinged every half second

            with ControlClient(str(sock_path)) as client:
                deadline = time.monotonic() + 30.0
                while not (reply := client.request("enable"))["ok"]:
                    assert time.monotonic() < deadline, reply
                    time.sleep(0.05)
                assert client.request("move", 0.6)["ok"]
                while (moving := client.request("status"))["state"] == "MOVING" and moving["trolley_position_m"] < 0.1:
                    time.sleep(0.01)
            assert moving["state"] == "MOVING", moving
            assert moving["trolley_position_m"] > 0.01
            daemon.send_signal(signal.SIGTERM)
            _, err = daemon.communicate(timeout=60)
            assert daemon.returncode == 0, err
            after = list(_notifications(notify, time.monotonic() + 0.5))
    assert "STOPPING=1" in after or "STOPPING=1" in messages + pings
    assert "controlled stop" in err

    files = sorted(log_dir.glob("*.mcap"))
    assert files
    for path in files:                      # finished: footer and closing magic, a summary section
        assert path.read_bytes().endswith(MCAP_MAGIC)
        with path.open("rb") as f:
            assert make_reader(f).get_summary() is not None
    ticks = [m for topic, _, m in read_messages(files, topics=[TICK_TOPIC])]
    events = [m for topic, _, m in read_messages(files, topics=[EVENT_TOPIC])]
    assert any(e["kind"] == "command" and e["data"]["command"] == "stop" and e["data"]["accepted"] for e in events)
    last = ticks[-10:]
    summary = [(t["state"], t["time_s"], t["trolley_position_m"], t["swing_angle_rad"]) for t in last]
    # settled (HOLDING), then disabled: how many ticks each lasts depends on how fast lockstep runs against
    # the wall clock the stop polls with, so the states are judged from the stop's settling on
    moved = [i for i, t in enumerate(ticks) if t["state"] == "MOVING"]
    after = [t["state"] for t in ticks[moved[-1] + 1:]]
    assert after and after[0] == "HOLDING" and after[-1] == "DISABLED", summary
    assert set(after) == {"HOLDING", "DISABLED"} and after.index("DISABLED") == after.count("HOLDING"), summary
    first, final = last[0], last[-1]
    speed = abs(final["trolley_position_m"] - first["trolley_position_m"]) / (final["time_s"] - first["time_s"])
    assert speed < 0.005, summary                              # at rest (the gateway's settle speed)
    assert all(abs(t["swing_angle_rad"]) < 0.0087 for t in last), summary    # |θ| < 0.5°
    at_rest = last[-1]["trolley_position_m"]
    assert moving["trolley_position_m"] < at_rest < 0.6      # stopped short of the target, past the SIGTERM point
    held = [t for t in ticks if t["state"] == "HOLDING"]
    assert held and abs(held[-1]["trolley_position_m"] - at_rest) < 0.002


def test_demo_says_a_refusal_once_and_a_bad_log_dir_leaves_no_bus_open(tmp_path):
    refused = subprocess.run([CRANEGW, "demo", "--target", "5", "--json", "--log-dir", str(tmp_path)],
                             capture_output=True, text=True, timeout=120)
    assert refused.returncode == ExitCode.REFUSED
    assert refused.stderr == "cranegw: refused: target 5 m outside the travel limits -0.1 … 2 m\n"
    bad = subprocess.run([CRANEGW, "demo", "--log-dir", "/proc/nope"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == ExitCode.USAGE
    assert bad.stderr == "cranegw: No such file or directory: /proc/nope\n"


def test_limit_sets_and_lifts_the_speed_limit(lockstep, sock_path):
    s = ("--socket", str(sock_path))
    code, out, _ = run_cli("limit", "0.05", *s)
    assert code == ExitCode.OK and "0.05 m/s" in out
    with ControlClient(str(sock_path)) as client:
        assert client.request("status")["external_speed_limit_m_s"] == 0.05
    assert run_cli("limit", *s)[0] == ExitCode.USAGE                   # a speed, or --off
    assert run_cli("limit", "0.1", "--off", *s)[0] == ExitCode.USAGE
    assert run_cli("limit", "--", "-1", *s)[0] == ExitCode.USAGE
    assert run_cli("limit", "--off", *s)[0] == ExitCode.OK
    with ControlClient(str(sock_path)) as client:
        assert client.request("status")["external_speed_limit_m_s"] is None
