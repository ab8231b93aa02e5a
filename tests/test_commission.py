"""Commissioning (issue 27): the gateway's room, the socket request, `cranegw commission` and
`cranegw demo --commission`, on the simulated crane with a plant unlike the gateway's config."""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from cranegw.cli.demo import LocalCrane
from cranegw.config import Config, load_config, with_overrides
from cranegw.core.identify import IdentificationError
from cranegw.core.manual import stopping_distance
from cranegw.gateway import GatewayState
from cranegw.gateway.commission import Commissioning, CommissionPlan
from devtools.harness import RunningDaemon

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
PLANT_PATH = ROOT / "config" / "plants" / "lab-heavy.yaml"
PLANT = load_config(PLANT_PATH)
RANGE = [-0.05, 1.0]


async def _commission(cfg: Config, target: Any, during: Callable[[LocalCrane, dict], None] | None = None,
                      setup: Callable[[LocalCrane], None] | None = None) -> tuple[LocalCrane, list, list]:
    """Commission the simulated lab-heavy plant in lockstep; `during(crane, status)` runs at every poll."""
    crane = LocalCrane(with_overrides(cfg, daemon={"tick_source": "lockstep"}), plant=PLANT)
    records, events = [], []
    crane.daemon.on_tick.append(records.append)
    crane.daemon.on_event.append(events.append)
    if setup is not None:
        setup(crane)
    gateway = crane.daemon.gateway
    async with crane:
        while not gateway.ready():
            await asyncio.sleep(0.01)
        assert crane.request("enable")["ok"]
        reply = crane.request("commission", target)
        assert reply["ok"], reply
        while gateway.commissioning is not None:
            if during is not None:
                during(crane, gateway.status(crane.daemon.now()))
            await asyncio.sleep(0.01)
        for _ in range(20):      # a few ticks more: the law and the state after the end
            await asyncio.sleep(0.01)
    return crane, records, events


def run(coro: Any) -> Any:
    return asyncio.run(asyncio.wait_for(coro, 120))


@pytest.fixture(scope="module")
def commissioned():
    progress: list[float] = []
    crane, records, events = run(_commission(Config(), {"range": RANGE, "speed_cap": 0.8},
                                             lambda crane, status: progress.append(status["commission"]["progress"])))
    return crane, records, events, progress


def test_commissioning_identifies_the_plant_within_the_goals(commissioned):
    crane, _, _, progress = commissioned
    result = crane.daemon.gateway.commissioned
    assert result["state"] == "done" and result["ended"] and result["error"] is None
    found = {key: entry["value"] for key, entry in result["identified"].items()}
    truth = PLANT.sim.plant(PLANT.crane)
    assert found["crane.rope_length_m"] == pytest.approx(truth.rope_length_m, rel=0.01)
    assert result["total_mass_kg"]["value"] == pytest.approx(truth.trolley_mass_kg + truth.payload_mass_kg, rel=0.03)
    assert found["crane.payload_mass_kg"] == pytest.approx(truth.payload_mass_kg, rel=0.05)
    assert found["crane.friction_coulomb_n"] == pytest.approx(truth.friction_coulomb_n, rel=0.10)
    assert found["crane.swing_sensor_zero_deg"] == pytest.approx(PLANT.sim.sensors.angle_offset_deg, abs=0.02)
    assert result["crane_time_s"] < 120.0 and result["late_ticks"] == 0
    # progress in status rose from the start to the end
    assert progress[0] < 0.1 and progress == sorted(progress) and progress[-1] > 0.6


def test_every_motion_stays_in_the_range_and_below_the_cap(commissioned):
    _, records, _, _ = commissioned
    positions = [r["trolley_position_m"] for r in records if "trolley_position_m" in r]
    planned = [r["planned_velocity_m_s"] for r in records if "planned_velocity_m_s" in r]
    assert RANGE[0] <= min(positions) and max(positions) <= RANGE[1]
    assert max(positions) - min(positions) > 0.3      # it did travel
    cap = 0.8 * Config().limits.rated_speed_m_s
    assert planned and max(abs(v) for v in planned) <= cap + 1e-9


def test_the_steps_are_events_and_the_configured_law_returns(commissioned):
    crane, _, events, _ = commissioned
    steps = [e.data.get("next") for e in events if e.kind == "commission" and "next" in e.data]
    assert steps == ["direction", "drive", "swing"]
    assert any(e.kind == "commission" and e.data.get("step") == "done" for e in events)
    modes = [e.message for e in events if e.kind == "mode"]
    assert modes == ["SEMIAUTOMATIC → MANUAL: commissioning drives the trolley",
                     "MANUAL → SEMIAUTOMATIC: commissioning ended"]
    gateway = crane.daemon.gateway
    assert gateway.state is GatewayState.HOLDING and gateway.mode == "SEMIAUTOMATIC"
    assert gateway.law.planner.kind == Config().planner.kind == "sun-fang"


def test_a_double_pendulum_gives_its_primary_length_and_its_second_frequency():
    from cranegw.cli.commission import frequencies, true_values

    double = load_config(ROOT / "config" / "plants" / "lab-double.yaml")

    async def scenario() -> dict:
        from cranegw.cli.demo import run_commission_demo

        return await run_commission_demo(Config(), double, tuple(RANGE), 0.8)

    result = run(scenario())
    assert result["state"] == "done"
    truth = true_values(double)
    assert result["identified"]["crane.rope_length_m"]["value"] == pytest.approx(truth["crane.rope_length_m"], rel=0.01)
    found = frequencies(result, double)
    assert found["primary_rad_s"] == pytest.approx(found["true_primary_rad_s"], rel=0.005)
    assert found["second_rad_s"] == pytest.approx(found["true_second_rad_s"], rel=0.01)


def test_commissioning_refuses_what_it_cannot_do_safely():
    async def scenario() -> None:
        crane = LocalCrane(with_overrides(Config(), daemon={"tick_source": "lockstep"}), plant=PLANT)
        gateway = crane.daemon.gateway
        async with crane:
            while not gateway.ready():
                await asyncio.sleep(0.01)
            disabled = crane.request("commission", {"range": RANGE, "speed_cap": 0.8})
            assert not disabled["ok"] and "enable first" in disabled["error"]
            assert crane.request("enable")["ok"]
            for target, why in (({"range": [0.2, 1.0], "speed_cap": 0.8}, "is not inside the range"),
                                ({"range": [-0.5, 1.0], "speed_cap": 0.8}, "within the travel limits"),
                                ({"range": RANGE, "speed_cap": 1.5}, "speed cap 1.5 outside"),
                                ({"range": [-0.05, 0.1], "speed_cap": 0.8}, "too short"),
                                ({"range": RANGE}, "commission takes")):
                reply = crane.request("commission", target)
                assert not reply["ok"] and why in reply["error"], (target, reply)
            zone = {"name": "pallet", "x_m": [0.7, 0.9], "top_m": 1.5, "margin_m": 0.05}
            assert crane.request("zone", {"action": "add", "zone": zone})["ok"]
            under = crane.request("commission", {"range": RANGE, "speed_cap": 0.8})
            assert not under["ok"] and "zone 'pallet' lies under the range" in under["error"]
            assert crane.request("zone", {"action": "remove", "name": "pallet"})["ok"]
            # a low zone under the range, which the load at 2 m − 0.75 m clears, is no obstacle
            low = {"name": "rail", "x_m": [0.7, 0.9], "top_m": 1.0, "margin_m": 0.05}
            assert crane.request("zone", {"action": "add", "zone": low})["ok"]
            assert crane.request("commission", {"range": RANGE, "speed_cap": 0.5, "dry_run": True})["ok"]
            dry = crane.request("commission", {"range": RANGE, "speed_cap": 0.5, "dry_run": True})
            assert dry["ok"] and gateway.commissioning is None and max(dry["speeds_m_s"]) == pytest.approx(0.15)
            assert crane.request("commission", {"range": RANGE, "speed_cap": 0.8})["ok"]
            for command, target in (("move", 0.5), ("jog", 0.5), ("disable", None), ("pause", None),
                                    ("zone", {"action": "remove", "name": "rail"})):
                reply = crane.request(command, target)
                assert not reply["ok"] and "commissioning runs" in reply["error"], command
            assert crane.request("zone", {"action": "list"})["ok"]

    run(scenario())


def test_stop_ends_commissioning_at_rest_without_a_fault():
    stopped: list[float] = []

    def stop_in_the_drive_step(crane: LocalCrane, status: dict) -> None:
        if status["commission"]["step"] == "drive" and not stopped:
            stopped.append(crane.daemon.now())
            assert crane.request("stop")["ok"]

    crane, records, _ = run(_commission(Config(), {"range": RANGE, "speed_cap": 0.8}, stop_in_the_drive_step))
    gateway = crane.daemon.gateway
    result = gateway.commissioned
    assert result["state"] == "failed" and "ended by the operator" in result["error"]
    assert gateway.state is GatewayState.HOLDING and gateway.fault is None
    assert "identified" not in result
    # it braked where it was, within the manual reference's stopping distance, not at the segment's end
    # the reference's period under way when the request came is already planned: it brakes from the next tick
    at_stop = records[next(i for i, r in enumerate(records) if r["time_s"] >= stopped[0]) + 1]
    speed = abs(at_stop["planned_velocity_m_s"])
    assert speed > 0.0
    cfg = Config()
    braking = stopping_distance(speed, at_stop["planned_acceleration_m_s2"], cfg.manual.accel_m_s2,
                                cfg.manual.jerk_m_s3)
    assert abs(records[-1]["planned_position_m"] - at_stop["planned_position_m"]) < braking + 0.002


def test_a_reversed_drive_faults_in_the_direction_check():
    def reverse(crane: LocalCrane) -> None:
        plant = crane.drive.node.plant
        advance = plant.advance
        plant.advance = lambda forces, duration: advance(tuple(-f for f in forces), duration)

    crane, records, _ = run(_commission(Config(), {"range": RANGE, "speed_cap": 0.8}, setup=reverse))
    gateway = crane.daemon.gateway
    assert gateway.state is GatewayState.FAULT
    assert "encoder sign inverted or drive reversed?" in gateway.fault
    assert gateway.commissioned["state"] == "failed" and gateway.commissioned["step"] == "direction"
    # it faulted within the few millimetres of the check, long before the range's end
    assert max(abs(r["trolley_position_m"]) for r in records if "trolley_position_m" in r) < 0.02


def test_the_direction_check_of_the_room_itself():
    cfg = Config()
    room = Commissioning(cfg, CommissionPlan((-0.05, 1.0), 0.8), 0.0, 0.0)
    room.step = "direction"
    room._open_segment(0.0)

    class Reference:
        def __init__(self) -> None:
            self.x = 0.0

        def sample(self, t: float):
            return ((self.x, 0.08, 0.0),)

        def stopping_positions(self, t: float):
            return (self.x,)

        def at_rest(self) -> bool:
            return False

    reference = Reference()
    for k in range(100):
        reference.x = 0.08 * k * 0.005
        room.demand(k * 0.005, -reference.x, 0.0, 5.0, reference)
        if room.finished:
            break
    assert room.fault is not None and "encoder sign inverted or drive reversed?" in room.fault
    assert reference.x < 0.005


def test_late_ticks_fail_the_fits():
    room = Commissioning(Config(), CommissionPlan((-0.05, 1.0), 0.8), 0.0, 0.0)
    room._ticks, room._gaps = 1000, 11
    with pytest.raises(IdentificationError, match="11 of 1000 ticks came late"):
        room._identify()


def test_an_encoder_scale_unlike_the_drives_fails_the_run():
    room = Commissioning(Config(), CommissionPlan((-0.05, 1.0), 0.8), 0.0, 0.0)
    room._scale_start, room._drive_position = (0.0, 0.0), 0.21
    room._check_scale(0.2)
    assert room.finished and room.fault is None and "encoder scale" in room.error and "ratio 0.9524" in room.error
    fine = Commissioning(Config(), CommissionPlan((-0.05, 1.0), 0.8), 0.0, 0.0)
    fine._scale_start, fine._drive_position = (0.0, 0.0), 0.2001
    fine._check_scale(0.2)
    assert not fine.finished and fine.results["scale"]["ratio"] == pytest.approx(0.9995)


@pytest.mark.slow
@pytest.mark.parametrize("protocol", ["dbc", "canopen"])
def test_installed_demo_commission_json(tmp_path, protocol):
    out = subprocess.run([str(BIN / "cranegw"), "demo", "--commission", "--plant", str(PLANT_PATH), "--json",
                          "--protocol", protocol, "--log-dir", str(tmp_path)], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["protocol"] == protocol
    # the encoder's scale is checked against the CiA 402 drive's position actual; DBC has no drive position
    if protocol == "canopen":
        assert result["scale"]["ratio"] == pytest.approx(1.0, abs=1e-3) and result["scale"]["encoder_m"] > 0.1
    else:
        assert result["scale"] is None
    for key, row in result["identified"].items():
        assert row["error"] == pytest.approx(row["identified"] - row["true"])
        if "goal" in row:
            assert row["goal"]["met"], (key, row)
    goals = result["validation_goals"]
    assert goals["ts_s"]["within_5_percent"] and goals["theta_max_deg"]["within_5_percent"]
    assert goals["residual_swing_deg"]["below_0_5_deg"]
    # what commissioning buys: the defaults' move on this plant does not settle quietly
    assert result["validation"]["defaults"]["residual_swing_deg"] > 0.5
    written = yaml.safe_load(Path(result["files"]["config"]).read_text())
    assert written["crane"]["rope_length_m"] == pytest.approx(0.95, rel=0.01)
    assert Path(result["files"]["report"]).read_text().startswith("# Commissioning report")


def test_installed_cranegw_commission_against_a_daemon(tmp_path):
    sock = tmp_path / "gw.sock"
    base = tmp_path / "gateway.yaml"
    base.write_text("# the site's config\ncontroller:\n  kp_n_m: 250.0\nlimits:\n  rated_speed_m_s: 0.3\n")
    cfg = load_config(base)
    with RunningDaemon(sock, cfg, tick_source="lockstep", plant=PLANT) as daemon:
        daemon.enable()
        cli = [str(BIN / "cranegw"), "commission", "--socket", str(sock), "--range", "-0.05", "1.0"]
        unconfirmed = subprocess.run(cli, capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
        assert unconfirmed.returncode == 2 and "--yes" in unconfirmed.stderr
        assert daemon.call(lambda: daemon.daemon.gateway.commissioning) is None
        out = subprocess.run([*cli, "--yes", "--out", str(tmp_path / "out"), "--config", str(base)],
                             capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stdout + out.stderr
        assert "commissioning would run in -0.05 … 1 m" in out.stdout and "step swing" in out.stdout
    text = (tmp_path / "out" / "crane.yaml").read_text()
    written = yaml.safe_load(text)
    # only the identified keys are added to the site's config; the rest stays as it was
    assert written["controller"] == {"kp_n_m": 250.0} and written["limits"] == {"rated_speed_m_s": 0.3}
    assert set(written["crane"]) == {"trolley_mass_kg", "payload_mass_kg", "rope_length_m", "friction_coulomb_n",
                                     "friction_kr_n_s2_m2", "swing_sensor_zero_deg"}
    assert text.count("# identified: ±") == 6
    assert math.isclose(written["crane"]["trolley_mass_kg"] + written["crane"]["payload_mass_kg"], 10.55, rel_tol=0.03)
    load_config(tmp_path / "out" / "crane.yaml")
    report = (tmp_path / "out" / "report.md").read_text()
    assert "![free swing](swing.png)" in report and (tmp_path / "out" / "swing.png").stat().st_size > 1000


def test_installed_cranegw_commission_asks_first_and_shows_the_range_and_speeds(tmp_path):
    import os
    import pty

    sock = tmp_path / "gw.sock"
    with RunningDaemon(sock, Config(), tick_source="lockstep", plant=PLANT) as daemon:
        daemon.enable()
        primary, secondary = pty.openpty()
        try:
            proc = subprocess.Popen([str(BIN / "cranegw"), "commission", "--socket", str(sock), "--range", "-0.05",
                                     "1.0", "--speed-cap", "0.5"], stdin=secondary, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
            os.write(primary, b"n\n")
            out, err = proc.communicate(timeout=60)
        finally:
            os.close(primary)
            os.close(secondary)
        assert proc.returncode == 0, err
        assert "within -0.05 … 1 m at up to 0.150 m/s. Start? [y/N]" in out and "not started" in out
        assert daemon.call(lambda: daemon.daemon.gateway.commissioning) is None
        assert daemon.state() == "HOLDING"
