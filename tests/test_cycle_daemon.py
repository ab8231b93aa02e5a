"""Cycles and variable zones through the daemon (issue 26): the zones' state file (written atomically on every
change, read back at start, a damaged one a clear error at start with nothing lost), the socket's requests in
process, and the installed `cranegw cycle`, `cranegw zone` and `cranegw demo --cycle` as subprocesses against
an installed `cranegw run` (lockstep with `sim-drive` through `cranegw-hub`)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from cranegw.cli.exitcodes import ExitCode
from cranegw.config import load_config
from cranegw.control.client import ControlClient
from cranegw.core.zones import Zone
from cranegw.daemon.zonestate import StateFileError, ZoneStateFile, read_zones, write_zones
from cranegw.gateway import Event, Gateway
from cranegw.io.hub import free_port
from cranegw.log.daemonlog import EVENT_DATA, EVENT_DATA_UNTYPED, EVENT_TOPIC
from cranegw.log.reader import read_messages
from devtools.harness import RunningDaemon
from devtools.viewers import violations

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
HOIST = ROOT / "config" / "hoist.yaml"
PALLET = Zone("pallet", (0.9, 1.0), None, 0.3, 0.05, fixed=False)


# ---- the state file -----------------------------------------------------------------------------------------

def test_the_state_file_round_trips_and_a_missing_one_is_no_zones(tmp_path):
    path = tmp_path / "state" / "zones.json"
    assert read_zones(path, ("trolley",), 2.0) == []
    write_zones(path, [PALLET])
    assert read_zones(path, ("trolley",), 2.0) == [PALLET]
    assert json.loads(path.read_text())["format"] == "cranegw-zones"
    assert [p.name for p in path.parent.iterdir()] == ["zones.json"]       # no temporary left behind


@pytest.mark.parametrize("text, expected", [
    ("{not json", "not JSON"),
    ('{"format": "other", "version": 1, "zones": []}', "not a cranegw-zones file"),
    ('{"format": "cranegw-zones", "version": 1, "zones": [{"name": "a", "x_m": [1, 0], "top_m": 1, '
     '"margin_m": 0.1}]}', "zones[0]"),
    (b"\xff\xfe", "cannot be read"),
])
def test_a_damaged_state_file_is_an_error_naming_it_and_is_left_as_it_is(tmp_path, text, expected):
    path = tmp_path / "zones.json"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    before = path.read_bytes()
    with pytest.raises(StateFileError) as caught:
        read_zones(path, ("trolley",), 2.0)
    assert str(path) in str(caught.value) and expected in str(caught.value)
    assert path.read_bytes() == before


def test_a_state_zone_that_clashes_with_the_config_stops_the_start(tmp_path):
    path = tmp_path / "zones.json"
    write_zones(path, [Zone("fixture", (0.9, 1.0), None, 0.3, 0.05, fixed=False)])
    with pytest.raises(StateFileError, match="the name is taken by a fixed zone"):
        ZoneStateFile(path, Gateway(load_config(HOIST))).load()


class _Shell:
    def __init__(self) -> None:
        self.on_event: list[Callable[[Event], None]] = []
        self.status_sections: dict = {}
        self.shell_events: list[Event] = []

    def shell_event(self, event: Event) -> None:
        self.shell_events.append(event)


def test_every_zone_change_is_written_and_a_failed_write_is_an_event_not_a_loss(tmp_path):
    gateway = Gateway(load_config(HOIST))
    state = ZoneStateFile(tmp_path / "zones.json", gateway)
    shell = _Shell()
    state.attach(shell)
    gateway.zones.add(PALLET)
    state.event(Event(1.0, "zone", "added", {"action": "add", "zone": PALLET.as_dict()}))
    assert read_zones(state.path, ("trolley",), 2.0) == [PALLET]
    state.path = tmp_path / "file" / "zones.json"
    (tmp_path / "file").write_text("a file where the directory should be")
    state.event(Event(2.0, "zone", "removed", {"action": "remove", "zone": PALLET.as_dict()}))
    assert shell.shell_events and shell.shell_events[0].data["persisted"] is False
    assert state.status()["written"] is False and gateway.zones.get("pallet") == PALLET


# ---- the socket, in process ---------------------------------------------------------------------------------

def test_cycle_and_zone_requests_over_the_socket(tmp_path):
    from cranegw.control.wire import RequestError, parse_request

    with pytest.raises(RequestError, match="cycle takes a mapping"):
        parse_request(b'{"command": "cycle", "target": [1, 2]}')
    with pytest.raises(RequestError, match="takes no target"):
        parse_request(b'{"command": "confirm", "target": 1}')
    with RunningDaemon(tmp_path / "gw.sock", load_config(HOIST), tick_source="lockstep") as d:
        d.enable()
        with ControlClient(str(d.socket_path)) as client:
            bad = client.request("cycle", {"name": "c", "entries": [{"name": "a", "position_m": {"trolley": 0.1}}]})
            assert not bad["ok"] and "entry 1 (a): give hook_height_m or rope_length_m" in bad["error"]
            reply = client.request("cycle", {"name": "c", "entries": [
                {"name": "a", "position_m": {"trolley": 0.2}, "hook_height_m": 0.8, "confirm": True}]})
            assert reply["ok"], reply
            assert client.request("status")["cycle"]["state"] == "running"
            d.wait_until(lambda: d.daemon.gateway.cycle.phase == "confirming", 60.0, "entry a waits")
            assert client.request("confirm")["ok"]
            cycle = client.request("status")["cycle"]
            assert cycle["state"] == "done" and cycle["entries"][0]["state"] == "reached"
            added = client.request("zone", {"action": "add", "zone": PALLET.as_dict()})
            assert added["ok"], added
            assert [z["name"] for z in client.request("zone", {"action": "list"})["zones"]][-1] == "pallet"


# ---- the installed commands ---------------------------------------------------------------------------------

def test_the_cli_reads_the_cycle_file_first_and_the_zone_actions_take_the_socket_anywhere(tmp_path):
    def cli(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([str(BIN / "cranegw"), *args], capture_output=True, text=True, timeout=60)

    missing = cli("cycle", str(tmp_path / "none.yaml"), "--socket", str(tmp_path / "none.sock"))
    assert missing.returncode == ExitCode.USAGE and f"{tmp_path / 'none.yaml'}: No such file" in missing.stderr
    for argv in (["zone", "--socket", str(tmp_path / "a.sock"), "list"], ["zone", "list", "--socket",
                                                                         str(tmp_path / "a.sock")]):
        out = cli(*argv)
        assert out.returncode == ExitCode.NO_DAEMON and str(tmp_path / "a.sock") in out.stderr, argv
    assert cli("cycle", "x.yaml", "--repeat", "0").returncode == ExitCode.USAGE


class Crane:
    """`cranegw-hub`, `sim-drive` and `cranegw run` as installed commands, lockstep, on config/hoist.yaml."""

    def __init__(self, run_dir: Path, state_file: Path):
        self.dir = run_dir
        self.sock = run_dir / "gw.sock"
        self.state_file = state_file
        hub_port = free_port()
        self.bus = f"remote:ws://127.0.0.1:{hub_port}/"
        self.procs: list[subprocess.Popen] = []
        self._start([BIN / "cranegw-hub", "--port", str(hub_port)], "hub")
        self._until(lambda: _listening(hub_port), 20, "the hub")
        self._start([BIN / "sim-drive", "--config", HOIST, "--bus", self.bus, "--lockstep"], "drive")
        self.gw = self.start_gateway()

    def start_gateway(self) -> subprocess.Popen:
        return self._start([BIN / "cranegw", "run", "--config", HOIST, "--bus", self.bus, "--tick-source",
                            "lockstep", "--socket", self.sock, "--log-dir", self.dir / "logs", "--state-file",
                            self.state_file], "gw")

    def _start(self, argv: list, name: str) -> subprocess.Popen:
        err = open(self.dir / f"{name}.err", "ab")      # noqa: SIM115 (closed with the process)
        proc = subprocess.Popen([str(a) for a in argv], stdout=subprocess.DEVNULL, stderr=err)
        err.close()
        self.procs.append(proc)
        return proc

    def _until(self, ok: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not ok():
            assert all(p.poll() is None for p in self.procs), f"a process died waiting for {what}: {self.stderr()}"
            assert time.monotonic() < deadline, f"no {what} within {timeout_s} s"
            time.sleep(0.2)

    def enable(self) -> None:
        self._until(lambda: self.cli("enable").returncode == 0, 60, "enable")

    def cli(self, *args: str, timeout_s: float = 60) -> subprocess.CompletedProcess:
        return subprocess.run([str(BIN / "cranegw"), *map(str, args)], capture_output=True, text=True,
                              timeout=timeout_s, env={**os.environ, "CRANEGW_SOCKET": str(self.sock)})

    def status(self) -> dict:
        out = self.cli("status", "--json")
        assert out.returncode == 0, out.stderr
        return json.loads(out.stdout)

    def stop_gateway(self) -> int:
        self.gw.send_signal(signal.SIGTERM)
        code = self.gw.wait(60)
        self.procs.remove(self.gw)
        return code

    def stderr(self) -> str:
        return (self.dir / "gw.err").read_text(errors="replace")

    def close(self) -> None:
        for proc in reversed(self.procs):
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(20)
                except subprocess.TimeoutExpired:
                    proc.kill()


def _listening(port: int) -> bool:
    import socket

    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


@pytest.fixture
def crane(tmp_path: Path) -> Iterator[Crane]:
    c = Crane(tmp_path, tmp_path / "state" / "zones.json")
    try:
        yield c
    finally:
        c.close()


@pytest.mark.slow
def test_installed_cycle_and_zones_against_a_running_daemon_and_the_zones_survive_a_restart(crane, tmp_path):
    crane.enable()
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nentries:\n  - name: in-the-fixture\n    position_m: {trolley: 0.42}\n"
                   "    hook_height_m: 0.5\n")
    refused = crane.cli("cycle", bad)
    assert refused.returncode == ExitCode.REFUSED, refused.stderr
    assert "entry 1 (in-the-fixture)" in refused.stderr and "'fixture'" in refused.stderr
    invalid = tmp_path / "invalid.yaml"
    invalid.write_text("name: x\nentries:\n  - name: a\n    position_m: {trolley: 0.1}\n    dwell_s: -1\n")
    usage = crane.cli("cycle", invalid)
    assert usage.returncode == ExitCode.USAGE and "entry 1 (a): dwell_s" in usage.stderr, usage.stderr
    long = tmp_path / "long.yaml"
    long.write_text("name: long\nentries:\n" + "".join(
        f"  - {{name: entry-{i:02d}{'x' * 32}, position_m: {{trolley: 0.123456789}}, hook_height_m: "
        "0.812345678, dwell_s: 12.5, confirm: true}\n" for i in range(32)))
    too_long = crane.cli("cycle", long)
    assert too_long.returncode == ExitCode.USAGE and "the control socket takes at most 4096" in too_long.stderr
    done = crane.cli("cycle", ROOT / "config/cycle-hoist.yaml", "--wait", "--timeout", "300", timeout_s=330)
    assert done.returncode == ExitCode.OK, (done.stdout, done.stderr)
    assert done.stdout.count("reached") == 4 and "cycle lab-pick-and-place done" in done.stdout
    assert [e["state"] for e in crane.status()["cycle"]["entries"]] == ["reached"] * 4
    assert "cycle      lab-pick-and-place done" in crane.cli("status").stdout
    assert crane.cli("pause").returncode == ExitCode.REFUSED          # no cycle runs
    steps = tmp_path / "steps.yaml"
    steps.write_text("name: steps\nentries:\n"
                     "  - {name: far, position_m: {trolley: 1.5}, hook_height_m: 0.8}\n"
                     "  - {name: wait, position_m: {trolley: 0.1}, hook_height_m: 0.8, confirm: true}\n"
                     "  - {name: far-again, position_m: {trolley: 1.5}, hook_height_m: 0.8}\n"
                     "  - {name: last, position_m: {trolley: 0.0}, hook_height_m: 0.8}\n")
    assert crane.cli("cycle", steps).returncode == ExitCode.OK
    paused = crane.cli("pause")
    assert paused.returncode == ExitCode.OK and "paused at entry 1 (far)" in paused.stdout, paused.stderr
    crane._until(lambda: crane.status()["state"] == "HOLDING", 60, "the pause's stop")
    assert crane.status()["cycle"]["phase"] == "paused"
    assert crane.cli("resume").returncode == ExitCode.OK
    crane._until(lambda: crane.status()["cycle"]["phase"] == "confirming", 120, "entry 2 waits")
    assert crane.cli("confirm").returncode == ExitCode.OK
    skipped = crane.cli("skip")
    assert skipped.returncode == ExitCode.OK and "entry 3 (far-again) skipped" in skipped.stdout, skipped.stdout
    assert crane.cli("stop").returncode == ExitCode.OK
    cycle = crane.status()["cycle"]
    assert cycle["state"] == "stopped"
    assert [(e["state"], e["reason"]) for e in cycle["entries"]] == [
        ("reached", None), ("reached", None), ("skipped", "skipped by the operator"),
        ("skipped", "stopped by the operator")]
    crane._until(lambda: crane.status()["state"] == "HOLDING", 60, "the stop")
    added = crane.cli("zone", "add", "pallet", "--x", "0.9", "1.0", "--top", "0.3", "--margin", "0.05")
    assert added.returncode == ExitCode.OK, added.stderr
    inside = crane.cli("zone", "add", "here", "--x", "-0.5", "1.9", "--top", "1.9", "--margin", "0.05")
    assert inside.returncode == ExitCode.REFUSED and "the load would lie within its margin" in inside.stderr
    assert json.loads(crane.state_file.read_text())["zones"][0]["name"] == "pallet"
    assert crane.stop_gateway() == 0
    crane.gw = crane.start_gateway()
    crane._until(lambda: crane.cli("zone", "list").returncode == 0, 60, "the restarted daemon")
    listing = crane.cli("zone", "list").stdout
    assert "pallet" in listing and "variable" in listing and "fixture" in listing
    assert crane.cli("zone", "remove", "pallet").returncode == ExitCode.OK
    assert json.loads(crane.state_file.read_text())["zones"] == []
    assert crane.stop_gateway() == 0
    crane.state_file.write_text('{"format": "cranegw-zones", "version": 1, "zones": [{"name": "x"')
    damaged = crane.state_file.read_bytes()
    crane.gw = crane.start_gateway()
    assert crane.gw.wait(60) == ExitCode.UNAVAILABLE
    assert f"state file {crane.state_file}: not JSON" in crane.stderr()
    assert crane.state_file.read_bytes() == damaged
    crane.procs.remove(crane.gw)


@pytest.mark.slow
@pytest.mark.parametrize("protocol", ["dbc", "canopen"])
def test_installed_demo_cycle_reports_every_entry_and_the_smallest_clearance(tmp_path, protocol):
    out = subprocess.run([str(BIN / "cranegw"), "demo", "--config", str(HOIST), "--protocol", protocol, "--cycle",
                          str(ROOT / "config/cycle-hoist.yaml"), "--json", "--log-dir", str(tmp_path)],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == ExitCode.OK, out.stderr
    report = json.loads(out.stdout)
    assert report["protocol"] == protocol and report["state"] == "done"
    entries = report["entries"]
    assert [e["name"] for e in entries] == ["pick", "drop", "shelf", "home"]
    assert all(e["state"] == "reached" and e["residual_swing_deg"] < 0.5 for e in entries), entries
    arrivals = [e["arrival_s"] for e in entries]
    assert arrivals == sorted(arrivals) and arrivals[0] > 0
    clear = report["clearance"]
    assert clear["margins_kept"] and clear["zone"] in ("fixture", "rack")
    assert clear["smallest_clearance_m"] >= 0.05
    assert clear["anticollision_trips"] == {"margin": 0, "collision": 0}      # legitimate operation trips nothing
    seen, failed, examples = violations(tmp_path)          # the log: every message valid against its schema
    assert failed == Counter() and examples == [] and seen[EVENT_TOPIC] > 10
    events = [m for _, _, m in read_messages(tmp_path, topics=[EVENT_TOPIC])]
    assert {key for e in events for key in e["data"]} - set(EVENT_DATA) <= set(EVENT_DATA_UNTYPED)
    transitions = [(e["data"]["index"], e["data"]["state"]) for e in events
                   if e["kind"] == "cycle" and "index" in e["data"]]
    assert transitions == [(i, state) for i in range(1, 5) for state in ("active", "reached")]
    assert [e["data"]["state"] for e in events if e["kind"] == "cycle" and "index" not in e["data"]] == \
        ["running", "done"]
    replayed = subprocess.run([str(BIN / "cranegw"), "replay", "--json", str(tmp_path)], capture_output=True,
                              text=True, timeout=120)
    assert replayed.returncode == ExitCode.OK, replayed.stderr
    moves = json.loads(replayed.stdout)["moves"]              # one per entry, each settled in the log
    assert len(moves) == 4 and all(m["ts_s"] is not None for m in moves), moves


def test_the_unit_keeps_the_state_file_in_its_state_directory_as_service_md_says():
    unit = (ROOT / "systemd" / "cranegw@.service").read_text()
    settings = dict(line.split("=", 1) for line in unit.splitlines() if "=" in line and not line.startswith("#"))
    assert settings["StateDirectory"] == "cranegw/%i" and settings["StateDirectoryMode"] == "0750"
    assert "--state-file /var/lib/cranegw/%i/zones.json" in settings["ExecStart"]
    service_md = " ".join((ROOT / "docs" / "SERVICE.md").read_text().split())
    assert "`--state-file /var/lib/cranegw/<instance>/zones.json`" in service_md and "StateDirectory=" in service_md
