"""Replay: analysis of a logged demo run, bit-exact rerun, candump export, play, SIGKILL tolerance."""

import asyncio
import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from cranegw.analysis import replay
from cranegw.cli.demo import run_demo
from cranegw.cli.exitcodes import ExitCode
from cranegw.cli.main import main as cli_main
from cranegw.config import Config, with_overrides
from cranegw.core.metrics import SettleRule
from cranegw.gateway import GatewayState
from cranegw.io.hub import running_hub
from cranegw.log.daemonlog import EVENT_TOPIC
from cranegw.log.reader import log_files, read_messages
from devtools.harness import running

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def demo_log(tmp_path_factory):
    log_dir = tmp_path_factory.mktemp("demo-log")
    result = asyncio.run(run_demo(Config(), 0.6, 12.0, log_dir=str(log_dir)))
    return log_dir, result


def test_replay_json_has_the_run_and_the_move(demo_log, capsys):
    log_dir, result = demo_log
    assert cli_main(["replay", str(log_dir), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["ticks"] == result.daemon.stats.ticks
    assert summary["frames"] > 3 * summary["ticks"]
    assert summary["faults"] == []
    assert [c["new"] for c in summary["target_changes"]] == [0.6]
    assert set(summary["tick_lateness_ms"]) == {"p50", "p99", "max"}
    assert summary["duration_s"] == pytest.approx(summary["ticks"] * 0.005, abs=0.02)
    (move,) = summary["moves"]
    for key in ("xf_m", "final_error_m", "theta_max_deg", "tsp_s", "tst_s", "ts_s", "force_max_n",
                "force_sq_integral_n2s", "residual_swing_deg"):
        assert key in move
    assert move["theta_max_deg"] == pytest.approx(result.metrics.theta_max_deg, rel=1e-6)
    assert abs(move["final_error_m"]) < 1e-3


def test_rerun_is_bit_exact_on_an_unchanged_build_and_not_with_another_gain(demo_log):
    log_dir, result = demo_log
    files = log_files([str(log_dir)])
    cfg = replay.config_of(files)
    same = replay.rerun(files, cfg)
    assert same.ticks == result.daemon.stats.ticks and same.differing == 0 and same.worst_force_n == 0.0
    changed = replay.rerun(files, with_overrides(cfg, controller={"kp_n_m": cfg.controller.kp_n_m + 1.0}))
    assert changed.differing > 0 and changed.worst_force_n > 1e-6 and changed.first_difference


@pytest.mark.parametrize("planner", ["zv", "sun-fang-measured"])
def test_a_planner_chosen_on_the_command_line_is_logged_and_reruns_bit_for_bit(planner, tmp_path, capsys):
    # 3 s of the move: not settled yet, which the demo's exit code says (4, as `move --wait` out of time)
    code = cli_main(["demo", "--planner", planner, "--duration", "3", "--log-dir", str(tmp_path), "--json"])
    assert code == ExitCode.TIMEOUT
    assert json.loads(capsys.readouterr().out)["planner"] == planner
    assert replay.config_of(log_files([str(tmp_path)])).planner.kind == planner
    assert cli_main(["replay", str(tmp_path), "--rerun"]) == 0
    assert "0 differ" in capsys.readouterr().out


def test_rerun_exit_codes(demo_log, tmp_path):
    log_dir, _ = demo_log
    assert cli_main(["replay", str(log_dir), "--rerun"]) == 0
    other = tmp_path / "other.yaml"
    other.write_text("controller:\n  kd_n_s_m: 31.0\n")
    assert cli_main(["replay", str(log_dir), "--rerun", "--config", str(other)]) == 1


def test_export_candump_and_csv_and_plot(demo_log, tmp_path):
    log_dir, _ = demo_log
    out = tmp_path / "x.log"
    assert cli_main(["replay", str(log_dir), "--export-candump", str(out)]) == 0
    lines = out.read_text().splitlines()
    assert lines and all(line.startswith("(") and "#" in line for line in lines[:50])
    assert any(" 010#" in line for line in lines)          # our command frames
    csv_path, png = tmp_path / "t.csv", tmp_path / "t.png"
    assert cli_main(["replay", str(log_dir), "--csv", str(csv_path), "--plot", str(png)]) == 0
    assert csv_path.read_text().count("\n") > 2000
    assert png.stat().st_size > 10_000


def test_start_end_window(demo_log):
    log_dir, _ = demo_log
    whole = replay.load_run([str(log_dir)])
    part = replay.load_run([str(log_dir)], start_s=0.2, end_s=0.6)
    assert 0 < len(part.ticks) < len(whole.ticks)


def test_play_resends_the_logged_frames(demo_log):
    log_dir, _ = demo_log
    with can.Bus(interface="virtual", channel="replay-play", receive_own_messages=False) as rx, \
            can.Bus(interface="virtual", channel="replay-play") as tx:
        sent = replay.play(log_files([str(log_dir)]), tx, speed=50.0, end_s=0.2)
        got = []
        while (msg := rx.recv(0.0)) is not None:
            got.append(msg)
    assert sent > 0 and len(got) == sent


def _wait_for(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def _request(path: Path, **request) -> dict:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(5)
        s.connect(str(path))
        s.sendall(json.dumps(request).encode() + b"\n")
        return json.loads(s.makefile().readline())


@pytest.mark.slow
def test_kill_9_mid_move_then_replay_reads_everything_before(tmp_path):
    """SIGKILL `cranegw run` mid-move (separate processes on a hub): replay reads all but the last second."""
    sock, log_dir = tmp_path / "gw.sock", tmp_path / "logs"
    procs = []
    with running_hub() as channel:
        bus = f"remote:{channel}"
        try:
            procs.append(subprocess.Popen([sys.executable, "-m", "sim_drive", "--bus", bus], cwd=ROOT,
                                          stderr=subprocess.DEVNULL))
            daemon = subprocess.Popen([sys.executable, "-m", "cranegw", "run", "--bus", bus, "--socket", str(sock),
                                       "--log-dir", str(log_dir)], cwd=ROOT, stderr=subprocess.DEVNULL)
            procs.append(daemon)
            assert _wait_for(sock.exists, 15)
            assert _wait_for(lambda: _request(sock, command="enable")["ok"], 20)
            assert _request(sock, command="move", target=0.6)["ok"]
            time.sleep(3.0)
            killed_at = time.time_ns()
            os.kill(daemon.pid, signal.SIGKILL)
            daemon.wait(10)
        finally:
            for p in procs:
                p.terminate()
                p.wait(10)
    run = replay.load_run([str(log_dir)])
    assert run.ticks, "nothing readable after SIGKILL"
    assert killed_at - run.last_ns < 1.5e9          # at most the last second (plus scheduling) is lost
    assert len(run.ticks) > 300
    ticks = [r["tick"] for r in run.ticks]
    assert ticks == list(range(ticks[0], ticks[0] + len(ticks)))   # no gap before the cut
    summary = replay.analyse(run, SettleRule.from_config(Config()))
    assert [c["new"] for c in summary["target_changes"]][-1] == 0.6
    assert dataclasses.is_dataclass(replay.config_of([str(log_dir)]))


def test_a_directory_with_several_runs_replays_the_latest(demo_log, tmp_path, capsys):
    log_dir, _ = demo_log
    both = tmp_path / "both"
    both.mkdir()
    asyncio.run(run_demo(Config(), 0.3, 3.0, log_dir=str(both)))
    for path in log_files([str(log_dir)]):
        (both / path.name).write_bytes(path.read_bytes())
    assert cli_main(["replay", str(both), "--json"]) == 0
    captured = capsys.readouterr()
    assert "2 runs" in captured.err
    summary = json.loads(captured.out)
    assert [c["new"] for c in summary["target_changes"]] == [0.3]     # the later run, not a merge
    assert len(summary["moves"]) == 1


def test_replay_errors_are_messages_with_exit_2(tmp_path, capsys):
    assert cli_main(["replay", str(tmp_path / "nothing.mcap")]) == 2
    foreign = tmp_path / "x.mcap"
    foreign.write_bytes(b"not an mcap file")
    assert cli_main(["replay", str(foreign)]) == 2
    assert "not a readable cranegw log" in capsys.readouterr().err


@pytest.mark.slow
def test_a_run_after_a_swing_sensor_loss_fallback_reruns_bit_for_bit(tmp_path):
    cfg = with_overrides(Config(), planner={"kind": "sun-fang-measured"},
                         daemon={"swing_loss_reaction": "fallback"})

    async def scenario() -> None:
        async with running(cfg, log_dir=tmp_path) as p:
            await p.start_move(0.4, moving_s=1.0)
            p.inject("stop", role="swing")                          # gone for good
            assert await p.until(lambda: p.gw.swing_loss.active and p.gw.state is GatewayState.HOLDING, 60.0)
            assert p.daemon.request("move", 0.1)["ok"] and p.gw.swing_loss.speed_limit == 0.2
            assert await p.until(lambda: p.gw.state is GatewayState.HOLDING, 60.0)
    asyncio.run(scenario())
    files = log_files([str(tmp_path)])
    result = replay.rerun(files, replay.config_of(files))
    assert result.ticks > 1000 and result.differing == 0
    events = [m for _, _, m in read_messages(files, [EVENT_TOPIC])]
    assert any("speed-limited" in e["message"] for e in events)


def test_a_log_written_before_the_layered_package_still_replays(capsys):
    old = ROOT / "tests/data/pre-layers.mcap"      # `cranegw demo --duration 2` of commit 6364faa
    assert cli_main(["replay", str(old), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["ticks"] > 400 and summary["faults"] == [] and len(summary["moves"]) == 1
    assert summary["moves"][0]["target_m"] == 0.6
    assert cli_main(["replay", str(old), "--rerun"]) == 2
    assert "written before cranegw logged its inputs in order" in capsys.readouterr().err


def test_replay_reports_times_from_the_logs_start_on_a_clock_that_starts_anywhere(tmp_path):
    # a real-time daemon's clock is the monotonic clock: thousands of seconds at the log's start
    from cranegw.log.daemonlog import DaemonLog
    from devtools.harness import RecordingRig

    rig = RecordingRig(t0=5000.0)
    log = DaemonLog(rig.cfg, str(tmp_path), "thread")
    log.attach(rig)
    rig.start_move(0.6)
    rig.run(1.0)
    rig.inject("masquerade", duration=0.02)          # another node sends our command: FAULT
    rig.run(0.5)
    log.close()
    cranegw = str(Path(sys.executable).parent / "cranegw")
    result = subprocess.run([cranegw, "replay", str(tmp_path), "--json"], capture_output=True, text=True, timeout=120)
    summary = json.loads(result.stdout)
    duration = summary["duration_s"]
    assert 1.4 < duration < 1.7 and duration == round(duration, 6)      # to the tick resolution, no float noise
    (change,) = summary["target_changes"]
    (move,) = summary["moves"]
    assert 0.0 <= change["time_s"] == move["start_s"] < 0.2
    assert change["new"] == move["target_m"] == 0.6
    fault = summary["faults"][0]["time_s"]
    assert 1.0 <= fault <= duration
    text = subprocess.run([cranegw, "replay", str(tmp_path)], capture_output=True, text=True, timeout=120).stdout
    assert f"fault at {fault:.3f} s:" in text
    files = log_files([str(tmp_path)])
    cfg = replay.config_of(files)
    changed = replay.rerun(files, with_overrides(cfg, controller={"kp_n_m": cfg.controller.kp_n_m + 1.0}))
    assert float(changed.first_difference.split(" at ")[1].split(" s")[0]) < duration


def test_replay_names_the_files_it_wrote(demo_log, tmp_path, capsys):
    log_dir, _ = demo_log
    csv_path, plot_path = tmp_path / "ticks.csv", tmp_path / "run.png"
    assert cli_main(["replay", str(log_dir), "--csv", str(csv_path), "--plot", str(plot_path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[-2:] == [f"csv: {csv_path}", f"plot: {plot_path}"] and csv_path.exists() and plot_path.exists()
    assert cli_main(["replay", str(log_dir), "--json", "--csv", str(csv_path)]) == 0
    assert json.loads(capsys.readouterr().out)["csv"] == str(csv_path)


def test_a_leg_over_zones_is_one_move_from_its_start_with_its_rope_phases():
    # the lift and the travel, then the later lowering: target events at several times, one move
    from cranegw.config import load_config
    from cranegw.log.daemonlog import event_message
    from devtools.harness import CoreRig

    cfg = load_config(Path(__file__).parents[1] / "config" / "hoist.yaml")
    rig = CoreRig(with_overrides(cfg, crane={"rope_length_m": 1.4}))
    rig.run(0.05)
    assert rig.request("enable")["ok"]
    rig.run(0.1)
    events = []
    rig.on_event.append(events.append)
    started = rig.t
    reply = rig.request("move", {"trolley": 1.5, "hoist": 1.4})
    assert reply["ok"] and reply["leg"]["zones_crossed"], reply
    while not rig.gw.leg_done(rig.t):
        assert rig.t - started < 60.0, "the leg did not end"
        rig.step()
    times = {round(e.time, 6) for e in events if e.kind == "target"}
    assert len(times) >= 2, "the lowering comes after the lift and the travel"
    ((start, end, targets, ropes),) = replay.find_moves(replay.Run(events=[event_message(e) for e in events]))
    assert start == pytest.approx(min(times)) and end is None
    assert targets == (1.5,) and ropes == [reply["leg"]["rope_travel_m"], 1.4]


def test_a_move_slowed_by_a_limit_request_reruns_bit_for_bit(tmp_path):
    """The limitation request is a command like the others: logged, and rerun at its time from the log."""
    async def scenario() -> None:
        async with running(Config(), log_dir=tmp_path) as p:
            await p.start_move(0.6, moving_s=2.5)
            assert p.daemon.request("limit", 0.05)["ok"] and p.gw.state is GatewayState.MOVING
            assert await p.until(lambda: p.gw.state is GatewayState.HOLDING, 60.0)
            assert p.daemon.request("limit", None)["ok"]
    asyncio.run(scenario())
    files = log_files([str(tmp_path)])
    result = replay.rerun(files, replay.config_of(files))
    assert result.ticks > 1000 and result.differing == 0
    events = [m for _, _, m in read_messages(files, [EVENT_TOPIC])]
    assert [e["data"]["new"] for e in events if e["kind"] == "limit"] == [0.05, None]
