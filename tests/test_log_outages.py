"""The environment fails, the crane does not: a full disk, the log directory removed, the log writer killed
or raising. Control goes on (the move settles, no fault), an event, the status and the metrics say that
logging stopped (why, how many messages were lost), and it resumes in a new file of the rotated set; the
files written stay valid MCAP (finished, or recoverable)."""

from __future__ import annotations

import asyncio
import contextlib
import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from prometheus_client import generate_latest

from cranegw.cli.exitcodes import ExitCode
from cranegw.cli.operator import format_status
from cranegw.daemon import sdnotify
from cranegw.daemon.metrics import PlantMetrics
from cranegw.gateway import GatewayState
from cranegw.io.hub import running_hub
from cranegw.log.daemonlog import EVENT_TOPIC, TICK_TOPIC, DaemonLog
from cranegw.log.files import RotatingMcapWriter
from cranegw.log.mcapfile import McapFile
from cranegw.log.outage import WriterHealth
from cranegw.log.reader import log_files, read_messages
from cranegw.log.recovery import recover
from cranegw.log.sinks import ProcessLogSink, ThreadLogSink
from devtools.harness import RecordingRig, running

VENV_BIN = Path(sys.executable).parent
CRANEGW = str(VENV_BIN / "cranegw")
MCAP_MAGIC = b"\x89MCAP0\r\n"
RETRY = {"retry_first_s": 0.1, "retry_max_s": 0.4}


@pytest.fixture
def small_disk(tmp_path):
    """A 1 MiB tmpfs (we are root here); skips, saying why, where mounting is impossible (the injected-ENOSPC
    test covers the behaviour there)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(disk)], capture_output=True,
                             text=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({mounted.stderr.strip()}): the injected ENOSPC test runs instead")
    try:
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)


def fill(disk: Path) -> Path:
    """Fill the file system of `disk` to the last block."""
    filler = disk / "filler"
    with open(filler, "wb", buffering=0) as f, contextlib.suppress(OSError):
        while True:
            f.write(b"\0" * 4096)
    return filler


async def until(condition, wall_s: float = 20.0) -> bool:
    deadline = time.monotonic() + wall_s
    while not condition() and time.monotonic() < deadline:
        await asyncio.sleep(0.01)
    return condition()


async def outage_during_a_move(log_dir: Path, fail, repair, writer: str = "thread", target: float = 0.6):
    """A lockstep crane logging to `log_dir` moves to `target`; `fail()` once it moves, `repair()` once the
    status says logging stopped. Returns (pair, the status while stopped, the status at the end, the
    metrics exposition while stopped); `pair.service_lines` are the lines `systemctl status` showed."""
    service_lines: list[str] = []
    async with contextlib.AsyncExitStack() as stack:
        patch = stack.enter_context(pytest.MonkeyPatch.context())
        patch.setattr(sdnotify, "status", service_lines.append)
        pair = await stack.enter_async_context(running())
        daemon_log = DaemonLog(pair.daemon.cfg, str(log_dir), writer, **RETRY)
        daemon_log.attach(pair.daemon)
        metrics = PlantMetrics(pair.gw, "test", daemon_log.sink)
        stack.callback(daemon_log.close)     # after the crane has stopped
        # twice real time until logging resumes: the move (~5 s) lasts through the outage, and a chunk is on
        # disk before it; the rest of the move runs at lockstep's own speed
        started = time.monotonic()
        outage_over: list[bool] = []
        pair.daemon.backpressure.append(
            lambda: not outage_over and pair.daemon.now() > 2.0 * (time.monotonic() - started))
        await pair.start_move(target, moving_s=0.3)
        # a chunk on disk before the failure: the file it cuts short has something to recover
        assert await until(lambda: any(True for _ in read_messages(log_files(log_dir)[-1:])))
        fail()
        log_status = lambda: pair.daemon.request("status")["log"]  # noqa: E731
        assert await until(lambda: not log_status()["writing"]), log_status()
        stopped = pair.daemon.request("status")
        scraped = generate_latest(metrics.registry).decode()
        repair()
        assert await until(lambda: log_status()["writing"]), log_status()
        outage_over.append(True)
        assert await until(lambda: pair.gw.state is GatewayState.HOLDING and pair.gw.tick_index > 0)
        await pair.run_for(0.5)
        end = pair.daemon.request("status")
    pair.service_lines = service_lines
    return pair, stopped, end, scraped


def assert_control_went_on(pair, target: float = 0.6) -> None:
    assert pair.faults() == [] and pair.gw.fault is None
    # logging stopped while the crane moved: the move went on through the outage
    stopped_at = next(e.time for e in pair.events if e.kind == "log")
    moving = [r["time_s"] for r in pair.records if r["state"] == "MOVING"]
    assert moving[0] < stopped_at < moving[-1], (moving[0], stopped_at, moving[-1])
    assert pair.gw.state is GatewayState.HOLDING
    assert abs(pair.records[-1]["trolley_position_m"] - target) < 0.002
    # never blocked by the log: lockstep ran every tick, none missed
    assert pair.records[-1]["missed_ticks"] == 0


def assert_outage_reported(pair, stopped_status: dict, end: dict, cause: str) -> dict:
    log, stopped = end["log"], stopped_status["log"]
    assert stopped["cause"] == cause and stopped["reason"] and stopped["lost"] >= 0
    assert "log        STOPPED" in format_status(stopped_status)
    assert f"({log['outages']} outages, {log['lost_total']} messages lost in all)" in format_status(end)
    # systemctl status said so while it lasted, and no more once logging resumed
    said = [line for line in pair.service_lines if "logging stopped: " in line]
    assert said and said[0].endswith(f"logging stopped: {stopped['reason']}"), pair.service_lines
    assert "logging stopped" not in pair.service_lines[-1]
    assert log["writing"] and log["outages"] == 1 and log["outages_by_cause"] == {cause: 1}
    last = log["last_outage"]
    assert last["cause"] == cause and last["lost"] > 0 and log["lost_total"] == last["lost"]
    kinds = [(e.kind, e.data.get("writing")) for e in pair.events if e.kind == "log"]
    assert kinds == [("log", False), ("log", True)], kinds
    resumed = [e for e in pair.events if e.kind == "log"][-1]
    assert resumed.data["lost"] == last["lost"] and str(last["lost"]) in resumed.message
    return last


def assert_files_valid(log_dir: Path, tmp_path: Path, resumed_in: str, lost: int) -> None:
    files = log_files(log_dir)
    names = [p.name for p in files]
    assert resumed_in in names
    newest = files[-1]
    assert newest.name == resumed_in and newest.read_bytes().endswith(MCAP_MAGIC)   # finished
    for index, path in enumerate(files):
        if not path.read_bytes().endswith(MCAP_MAGIC):             # the file cut short: recoverable
            assert recover(path, tmp_path / f"recovered-{index}.mcap") > 0
    events = [m for topic, _, m in read_messages(files, topics=[EVENT_TOPIC])]
    resumed = [e for e in events if e["kind"] == "log"]
    assert [e["data"]["writing"] for e in resumed] == [True]     # the stopped event itself was lost, counted
    assert resumed[0]["data"]["lost"] == lost
    ticks = [m for topic, _, m in read_messages([newest], topics=[TICK_TOPIC])]
    assert ticks and ticks[-1]["state"] == "HOLDING"
    # the set reads as one run; a file cut short in it is reported as such (exit 6), and read up to its cut
    cut = [p.name for p in files if not p.read_bytes().endswith(MCAP_MAGIC)]
    replay = subprocess.run([CRANEGW, "replay", str(log_dir), "--json", "--allow-damaged"], capture_output=True,
                            text=True, timeout=120)
    assert replay.returncode == 0, replay.stderr
    report = json.loads(replay.stdout)
    assert report["ticks"] >= len(ticks)
    assert sorted(Path(f["file"]).name for f in report["loss"]["files"] if f["summary"] == "missing") == cut
    if cut:
        strict = subprocess.run([CRANEGW, "replay", str(log_dir), "--json"], capture_output=True, text=True,
                                timeout=120)
        assert strict.returncode == ExitCode.DAMAGED_LOG, strict.stderr


def test_the_retry_waits_twice_as_long_each_time_up_to_its_bound():
    health = WriterHealth(retry_first_s=0.5, retry_max_s=8.0)
    health.stopped(100.0, "disk_full", "No space left on device", lost=3)
    waits, now = [], 100.0
    for _ in range(7):
        waits.append(round(health.next_retry_at - now, 6))
        now = health.next_retry_at
        assert health.retry_due(now) and not health.retry_due(now - 1e-6)
        health.retry_failed(now, "No space left on device")
        health.lose()
    assert waits == [0.5, 1.0, 2.0, 4.0, 8.0, 8.0, 8.0]
    status = health.as_dict(now)
    assert status["lost"] == 3 + 7 and status["retries"] == 7 and status["next_retry_s"] == 8.0
    health.resumed(now + 1.0, "cranegw-x-0002.mcap")
    assert health.last_outage == {"cause": "disk_full", "reason": "No space left on device",
                                  "duration_s": round(now + 1.0 - 100.0, 3), "lost": 10,
                                  "resumed_in": "cranegw-x-0002.mcap"}
    assert health.as_dict(now + 1.0)["writing"] and health.lost_total == 10 and health.outages == 1


# --------------------------------------------------------------------------------------------- full disk

@pytest.mark.slow
@pytest.mark.parametrize("writer", ["thread", "process"])
def test_a_full_disk_stops_logging_never_the_crane_and_logging_resumes_when_space_is_freed(small_disk, tmp_path,
                                                                                           writer):
    log_dir = small_disk / "logs"
    fillers = []
    pair, stopped, end, scraped = asyncio.run(outage_during_a_move(
        log_dir, lambda: fillers.append(fill(small_disk)), lambda: fillers[0].unlink(), writer))
    assert_control_went_on(pair)
    last = assert_outage_reported(pair, stopped, end, "disk_full")
    assert last["reason"].startswith("No space left on device")
    assert 'cranegw_log_writing{instance="test"} 0.0' in scraped
    assert 'cranegw_log_outages_total{cause="disk_full",instance="test"} 1.0' in scraped
    assert_files_valid(log_dir, tmp_path, last["resumed_in"], last["lost"])


def test_an_injected_enospc_stops_logging_never_the_crane(tmp_path, monkeypatch):
    # the same without a file system to fill: every write fails with ENOSPC until "space is freed"
    full = []
    real_write = McapFile._write

    def write(self, data):
        if full:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real_write(self, data)

    monkeypatch.setattr(McapFile, "_write", write)
    log_dir = tmp_path / "logs"
    pair, stopped, end, scraped = asyncio.run(outage_during_a_move(log_dir, lambda: full.append(1), full.clear))
    assert_control_went_on(pair)
    last = assert_outage_reported(pair, stopped, end, "disk_full")
    assert 'cranegw_log_lost_total{instance="test"}' in scraped
    assert_files_valid(log_dir, tmp_path, last["resumed_in"], last["lost"])


# ------------------------------------------------------------------------------- the directory removed

@pytest.mark.parametrize("writer", ["thread", "process"])
def test_the_log_directory_removed_mid_move_is_made_anew(tmp_path, writer):
    log_dir = tmp_path / "logs"
    pair, stopped, end, _ = asyncio.run(outage_during_a_move(log_dir, lambda: shutil.rmtree(log_dir),
                                                             lambda: None, writer))
    assert_control_went_on(pair)
    last = assert_outage_reported(pair, stopped, end, "file_removed")
    assert "was removed" in last["reason"]
    assert log_dir.is_dir()
    assert_files_valid(log_dir, tmp_path, last["resumed_in"], last["lost"])
    # the set goes on: the new file's sequence follows the removed one's
    assert int(last["resumed_in"].rsplit("-", 1)[1].split(".")[0]) >= 2


# --------------------------------------------------------------------------------------- the writer killed

def test_the_killed_writer_process_is_replaced(tmp_path):
    log_dir = tmp_path / "logs"
    killed = []

    def kill():
        sink = pair_log[0]
        killed.append(sink.writer_pid)
        os.kill(sink.writer_pid, signal.SIGKILL)

    pair_log: list = []
    real_init = DaemonLog.__init__

    def remember(self, *args, **kwargs):
        real_init(self, *args, **kwargs)
        pair_log.append(self.sink)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(DaemonLog, "__init__", remember)
        pair, stopped, end, _ = asyncio.run(outage_during_a_move(log_dir, kill, lambda: None, "process"))
    assert_control_went_on(pair)
    last = assert_outage_reported(pair, stopped, end, "writer_died")
    assert f"process {killed[0]} died (killed by SIGKILL)" in last["reason"]
    assert_files_valid(log_dir, tmp_path, last["resumed_in"], last["lost"])


def test_a_raising_file_writer_stops_logging_until_a_new_file_is_written(tmp_path, monkeypatch):
    raising = []
    real_write = RotatingMcapWriter.write

    def write(self, *args, **kwargs):
        if raising:
            raising.clear()
            raise RuntimeError("injected writer failure")
        real_write(self, *args, **kwargs)

    monkeypatch.setattr(RotatingMcapWriter, "write", write)
    log_dir = tmp_path / "logs"
    # the failure clears itself: the retry writes a new file
    pair, stopped, end, _ = asyncio.run(outage_during_a_move(log_dir, lambda: raising.append(1), lambda: None))
    assert_control_went_on(pair)
    last = assert_outage_reported(pair, stopped, end, "write_failed")
    assert last["reason"] == "RuntimeError: injected writer failure"
    assert_files_valid(log_dir, tmp_path, last["resumed_in"], last["lost"])
    # not an I/O failure: the file before it was finished, not cut short
    assert all(p.read_bytes().endswith(MCAP_MAGIC) for p in log_files(log_dir))


def test_a_dying_writer_thread_is_replaced(tmp_path, monkeypatch):
    dying = []
    real_batch = ThreadLogSink._write_batch

    def batch(self):
        if dying:
            dying.clear()
            raise RuntimeError("injected writer thread death")
        real_batch(self)

    monkeypatch.setattr(ThreadLogSink, "_write_batch", batch)
    log_dir = tmp_path / "logs"
    pair, stopped, end, _ = asyncio.run(outage_during_a_move(log_dir, lambda: dying.append(1), lambda: None))
    assert_control_went_on(pair)
    last = assert_outage_reported(pair, stopped, end, "writer_died")
    assert last["reason"] == "the writer thread died: RuntimeError: injected writer thread death"
    assert_files_valid(log_dir, tmp_path, last["resumed_in"], last["lost"])


# ------------------------------------------------------------------------- the installed daemon, in processes

@contextlib.contextmanager
def _process(argv: list[str], **kwargs):
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, **kwargs)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


def _cli(*argv: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([CRANEGW, *argv], capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow
def test_cranegw_run_keeps_moving_when_its_log_directory_is_removed(tmp_path):
    config = tmp_path / "crane.yaml"
    config.write_text("daemon:\n  tick_source: lockstep\n  encoder_timeout_periods: 20\n")
    sock, log_dir = str(tmp_path / "cranegw.sock"), tmp_path / "logs"
    with running_hub(30.0) as channel:
        bus = f"remote:{channel}"
        with _process([str(VENV_BIN / "sim-drive"), "--lockstep", "--config", str(config), "--bus", bus]), \
                _process([CRANEGW, "run", "--config", str(config), "--bus", bus, "--socket", sock,
                          "--log-dir", str(log_dir)]) as daemon:
            deadline = time.monotonic() + 60
            while _cli("enable", "--socket", sock).returncode != 0:
                assert daemon.poll() is None and time.monotonic() < deadline, daemon.stderr.read()
                time.sleep(0.2)
            mover = subprocess.Popen([CRANEGW, "move", "0.6", "--wait", "--timeout", "120", "--socket", sock],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            while json.loads(_cli("status", "--json", "--socket", sock).stdout)["state"] != "MOVING":
                assert time.monotonic() < deadline
                time.sleep(0.05)
            shutil.rmtree(log_dir)
            out, err = mover.communicate(timeout=120)
            assert mover.returncode == 0, (out, err)                 # the move settled, no fault
            deadline = time.monotonic() + 30
            while not (status := json.loads(_cli("status", "--json", "--socket", sock).stdout))["log"]["outages"]:
                assert time.monotonic() < deadline, status["log"]
                time.sleep(0.1)
            while not status["log"]["writing"]:
                assert time.monotonic() < deadline, status["log"]
                time.sleep(0.1)
                status = json.loads(_cli("status", "--json", "--socket", sock).stdout)
            assert status["state"] == "HOLDING" and status.get("fault") in (None, "")
            daemon.send_signal(signal.SIGTERM)
            _, daemon_err = daemon.communicate(timeout=60)
            assert daemon.returncode == 0, daemon_err
    log = status["log"]
    last = log["last_outage"]
    assert log["outages_by_cause"] == {"file_removed": 1} and last["lost"] > 0
    assert "logging stopped" in daemon_err and "logging resumed" in daemon_err
    files = log_files(log_dir)
    assert files[0].name == last["resumed_in"]
    assert all(p.read_bytes().endswith(MCAP_MAGIC) for p in files)       # finished at SIGTERM
    replay = _cli("replay", str(log_dir), "--json")
    assert replay.returncode == 0, replay.stderr


def test_a_log_still_stopped_at_the_end_closes_without_an_error_and_says_what_it_lost(tmp_path, monkeypatch,
                                                                                     caplog):
    # on the frame-by-frame rig: the disk never frees, the crane settles, the log closes quietly but honestly
    def write(self, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    rig = RecordingRig()
    daemon_log = DaemonLog(rig.cfg, str(tmp_path / "logs"), "thread", flush_interval_s=0.05, **RETRY)
    daemon_log.attach(rig)
    rig.start_move(0.6)
    deadline = time.monotonic() + 20
    while not any(True for _ in read_messages(log_files(tmp_path / "logs"))):     # a chunk on disk
        assert time.monotonic() < deadline
        rig.step(2)
        time.sleep(0.01)
    monkeypatch.setattr(McapFile, "_write", write)
    deadline = time.monotonic() + 20
    while not any(e.kind == "log" for e in rig.events):
        assert time.monotonic() < deadline
        rig.step(20)
        time.sleep(0.01)
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 20.0), rig.gw.fault
    assert rig.faults_logged() == []
    (stopped,) = [e for e in rig.events if e.kind == "log"]
    assert stopped.data["cause"] == "disk_full" and "dropped and counted" in stopped.message
    daemon_log.close()                          # no exception: logging is not a safety function
    health = daemon_log.sink.health()
    assert not health["writing"] and health["lost"] > 0 and health["retries"] >= 1
    assert f"{health['lost']} messages lost" in caplog.text
    # the retries that could not write left no file behind: the one file cut short, recoverable
    monkeypatch.undo()
    (cut,) = log_files(tmp_path / "logs")
    assert recover(cut, tmp_path / "recovered.mcap") > 0


# ---------------------------------------------------------------------------- the count of what was lost

SCHEMA = {"title": "t", "type": "object", "properties": {"tick": {"type": "integer"}}}


def logged_ticks(log_dir: Path) -> list[int]:
    return [m["tick"] for topic, _, m in read_messages(log_files(log_dir)) if topic == "/tick"]


def wait_for(condition, wall_s: float = 20.0) -> None:
    deadline = time.monotonic() + wall_s
    while not condition():
        assert time.monotonic() < deadline
        time.sleep(0.01)


def test_every_message_is_in_a_file_or_counted_lost_thread_writer(tmp_path, monkeypatch):
    sink = ThreadLogSink(tmp_path, {"/tick": SCHEMA}, flush_interval_s=0.05, **RETRY)
    for k in range(50):
        sink.log("/tick", k, {"tick": k})
    wait_for(lambda: len(logged_ticks(tmp_path)) == 50)
    full = [1]
    real_write = McapFile._write
    monkeypatch.setattr(McapFile, "_write", lambda self, data: (_ for _ in ()).throw(
        OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))) if full else real_write(self, data))
    for k in range(50, 500):
        sink.log("/tick", k, {"tick": k})
        time.sleep(0.001)
    wait_for(lambda: not sink.health()["writing"])
    full.clear()
    wait_for(lambda: sink.watch() and sink.health()["writing"])
    for k in range(500, 600):
        sink.log("/tick", k, {"tick": k})
    sink.close()
    health = sink.health()
    ticks = logged_ticks(tmp_path)
    assert ticks[:50] == list(range(50)) and ticks[-100:] == list(range(500, 600))
    assert len(ticks) + health["lost_total"] == 600 and sink.dropped == 0
    assert health["last_outage"]["lost"] == health["lost_total"] > 0


def test_every_message_is_in_a_file_or_counted_lost_process_writer(tmp_path):
    sink = ProcessLogSink(tmp_path, {"/tick": SCHEMA}, flush_interval_s=0.05, **RETRY)
    sent = 0

    def send(n: int) -> None:
        nonlocal sent
        for _ in range(n):
            sink.log("/tick", sent, {"tick": sent})
            sent += 1
            sink.watch()
            time.sleep(0.001)

    send(300)
    pid = sink.writer_pid
    os.kill(pid, signal.SIGKILL)
    send(200)                                  # into a pipe nobody reads, then refused: all counted lost
    wait_for(lambda: (sink.watch(), sink.health()["writing"])[1] and sink.writer_pid not in (None, pid))
    send(100)
    sink.close()
    health = sink.health()
    ticks = logged_ticks(tmp_path)
    assert ticks[-100:] == list(range(500, 600)) and sink.dropped == 0
    # never fewer counted than lost; more only by a chunk closed in the instant before the kill, before the
    # writer could report it (~50 ms of messages here)
    assert 600 <= len(ticks) + health["lost_total"] <= 600 + 60, (len(ticks), health["lost_total"])
    assert health["outages_by_cause"] == {"writer_died": 1} and "SIGKILL" in health["last_outage"]["reason"]


def test_a_writer_whose_pipe_breaks_before_its_exit_status_is_reported_with_its_cause(tmp_path, monkeypatch):
    """The kernel closes a killed process's pipe before its exit status is there (a loaded machine can hold
    that gap open for a while): the death waits for the status, so the reason names the signal."""
    sink = ProcessLogSink(tmp_path, {"/tick": SCHEMA}, flush_interval_s=0.05, **RETRY)
    for tick in range(100):
        sink.log("/tick", tick, {"tick": tick})
    process, killed_at = sink._process, []
    real_poll = process.poll
    monkeypatch.setattr(process, "poll", lambda: None if time.monotonic() - killed_at[0] < 0.3 else real_poll())
    pid = sink.writer_pid
    os.kill(pid, signal.SIGKILL)
    killed_at.append(time.monotonic())
    for tick in range(100, 400):
        sink.log("/tick", tick, {"tick": tick})
        sink.watch()
        time.sleep(0.002)
    wait_for(lambda: (sink.watch(), sink.health()["writing"])[1] and sink.writer_pid not in (None, pid))
    sink.close()
    health = sink.health()
    assert health["outages_by_cause"] == {"writer_died": 1}
    assert f"process {pid} died (killed by SIGKILL)" in health["last_outage"]["reason"], health
    assert 400 <= len(logged_ticks(tmp_path)) + health["lost_total"] <= 400 + 60
