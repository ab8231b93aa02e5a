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
from cranegw.core.scurve import PositioningReference, reference_curve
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
                     "MANUAL → SEMIAUTOMATIC: commissioning done; the anti-sway stop (sun-fang-measured) takes the "
                     "motion over"]
    assert events[-1].kind == "commission" and events[-1].data["step"] == "ended"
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
    stopped: list[tuple[float, dict]] = []

    def stop_in_the_drive_step(crane: LocalCrane, status: dict) -> None:
        if status["commission"]["step"] == "drive" and not stopped:
            stopped.append((crane.daemon.now(), crane.request("stop")))

    crane, records, _ = run(_commission(Config(), {"range": RANGE, "speed_cap": 0.8}, stop_in_the_drive_step))
    gateway = crane.daemon.gateway
    result = gateway.commissioned
    assert result["state"] == "failed" and "ended by the operator" in result["error"]
    assert gateway.state is GatewayState.HOLDING and gateway.fault is None
    assert "identified" not in result
    at, reply = stopped[0]
    assert reply["ok"] and reply["message"].startswith("stopping at ")
    target = float(reply["message"].split()[2])
    # it braked where it was, within the S-curve's stopping distance, not at the segment's end, and settled there
    at_stop = records[next(i for i, r in enumerate(records) if r["time_s"] >= at)]
    braking = PositioningReference.moving(reference_curve(Config().planner.reference), 0.0,
                                          (at_stop["planned_position_m"],), (at_stop["planned_velocity_m_s"],))
    # ahead of where it was, and near the S-curve's stop from the record's position and speed: that estimate
    # leaves out the planned acceleration at the stop, which depends on the tick the request lands on (up to
    # 5.5 mm off seen on a loaded machine), hence 10 mm
    ahead = (target - at_stop["planned_position_m"]) * math.copysign(1.0, at_stop["planned_velocity_m_s"])
    assert ahead > 0.0
    assert abs(target - braking.stopping_positions(0.0)[0]) < 0.010
    assert abs(records[-1]["trolley_position_m"] - target) <= Config().planner.settle_tolerance_m


def _swing_amplitude_deg(crane: LocalCrane) -> float:
    """The simulated load's true swing amplitude, √(θ² + (θ̇/ω)²), in degrees."""
    model = crane.drive.node.plant.model
    (_, _, angle, rate), = model.axis_states()
    truth = PLANT.sim.plant(PLANT.crane)
    omega = math.sqrt(truth.gravity_m_s2 / truth.rope_length_m)
    return math.degrees(math.hypot(angle, rate / omega))


async def _stopped(trigger: Callable[[Any], bool], bare: bool = False, after_s: float = 12.0) -> dict:
    """Commission the lab-heavy plant, `cranegw stop` once `trigger(gateway)` holds; the load's swing then and
    `after_s` of crane time later. `bare`: the stop's law is the bare S-curve's (the brake without swing damping)."""
    crane = LocalCrane(with_overrides(Config(), daemon={"tick_source": "lockstep"}), plant=PLANT)
    gateway = crane.daemon.gateway
    if bare:
        gateway._anti_sway_stop_config = lambda swing, speed: with_overrides(gateway.cfg, planner={"kind": "reference"})
    out: dict = {"crane": crane}
    async with crane:
        while not gateway.ready():
            await asyncio.sleep(0.01)
        assert crane.request("enable")["ok"]
        assert crane.request("commission", {"range": RANGE, "speed_cap": 0.8})["ok"]
        stopped_at = None
        while stopped_at is None or crane.daemon.now() - stopped_at < after_s:
            if stopped_at is None and gateway.commissioning is not None and trigger(gateway):
                stopped_at = crane.daemon.now()
                out["at_stop_deg"] = _swing_amplitude_deg(crane)
                out["speed_at_stop_m_s"] = crane.drive.node.plant.model.axis_states()[0][1]
                out["reply"] = crane.request("stop")
            await asyncio.sleep(0.005)
        out["after_deg"] = _swing_amplitude_deg(crane)
        out["state"], out["fault"], out["mode"] = gateway.state, gateway.fault, gateway.mode
        out["planner"], out["commissioned"] = gateway.law.planner.kind, gateway.commissioned
    return out


def _cruising(gateway: Any) -> bool:
    """In the drive step's third segment (+⅔ of the cap), at its constant speed."""
    room = gateway.commissioning
    return room.step == "drive" and len(room._segments) == 3 and \
        gateway.law.planner.setpoints[0].velocity >= 0.99 * room.speeds[2]


def _swinging_free(gateway: Any) -> bool:
    room = gateway.commissioning
    return room.step == "swing" and gateway.last_tick - room.step_started > 2.0


@pytest.mark.slow
@pytest.mark.parametrize("trigger", [_cruising, _swinging_free], ids=["mid-segment", "mid-free-swing"])
def test_stop_during_commissioning_is_the_anti_sway_stop(trigger):
    stopped = run(_stopped(trigger))
    assert stopped["reply"]["ok"], stopped["reply"]
    # the load swung when the stop came, and the stop took the swing out: under a tenth, below 0.1°
    assert stopped["at_stop_deg"] > 0.5, stopped
    assert stopped["after_deg"] < 0.1 * stopped["at_stop_deg"] and stopped["after_deg"] < 0.1, stopped
    # it ended at rest, holding, no fault, under the configured law again
    assert stopped["state"] is GatewayState.HOLDING and stopped["fault"] is None
    assert stopped["mode"] == "SEMIAUTOMATIC" and stopped["planner"] == "sun-fang"
    result = stopped["commissioned"]
    assert result["ended"] and result["state"] == "failed" and "ended by the operator" in result["error"]
    if trigger is _cruising:
        assert stopped["speed_at_stop_m_s"] > 0.1


@pytest.mark.slow
def test_the_bare_brake_leaves_the_swing_the_anti_sway_stop_takes_out():
    bare = run(_stopped(_cruising, bare=True))
    anti_sway = run(_stopped(_cruising))
    # the same stop in the same segment: the bare S-curve's brake leaves most of the swing
    assert bare["after_deg"] > 0.5 * bare["at_stop_deg"] and bare["after_deg"] > 5 * anti_sway["after_deg"], \
        (bare, anti_sway)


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


def _true_config_file(path: Path) -> Path:
    """A site's crane.yaml as commissioning writes it, with the lab-heavy plant's own values."""
    from cranegw.cli.commission import true_values

    truth = true_values(PLANT)
    crane = {key.split(".")[1]: value for key, value in truth.items() if key.startswith("crane.")}
    path.write_text(yaml.safe_dump({"crane": crane}))
    return path


@pytest.mark.slow
def test_installed_cranegw_commission_validate_against_the_simulation(tmp_path):
    config = _true_config_file(tmp_path / "crane.yaml")
    sock = tmp_path / "gw.sock"
    cli = [str(BIN / "cranegw"), "commission", "--socket", str(sock), "--validate", str(config)]
    # a daemon still on the defaults is not validating the file: refused before anything moves
    with RunningDaemon(sock, Config(), tick_source="lockstep", plant=PLANT) as daemon:
        daemon.enable()
        wrong = subprocess.run([*cli, "--to", "0.6", "--yes"], capture_output=True, text=True, timeout=60)
        assert wrong.returncode == 3 and "the daemon does not run" in wrong.stderr, wrong.stderr
        assert "crane.rope_length_m: the daemon 0.75, the file 0.95" in wrong.stderr
        assert daemon.call(lambda: daemon.daemon.gateway.validation) is None and daemon.state() == "HOLDING"
    with RunningDaemon(sock, load_config(config), tick_source="lockstep", plant=PLANT) as daemon:
        daemon.enable()
        no_target = subprocess.run(cli, capture_output=True, text=True, timeout=60)
        assert no_target.returncode == 2 and "--to X" in no_target.stderr
        unconfirmed = subprocess.run([*cli, "--to", "0.6"], capture_output=True, text=True, timeout=60,
                                     stdin=subprocess.DEVNULL)
        assert unconfirmed.returncode == 2 and "--yes" in unconfirmed.stderr
        out = subprocess.run([*cli, "--to", "0.6", "--yes", "--out", str(tmp_path / "out")], capture_output=True,
                             text=True, timeout=300)
        assert out.returncode == 0, out.stdout + out.stderr
        assert out.stdout.count("goal met") == 3 and "MISSED" not in out.stdout
        assert daemon.state() == "HOLDING"
    result = json.loads((tmp_path / "out" / "validation.json").read_text())
    measured, predicted = result["measured"], result["predicted"]
    # the real move, on the crane, beside cranegw simulate's prediction for the same config
    assert measured["settled"] and abs(measured["xf_m"] - 0.6) <= 0.001
    assert measured["ts_s"] == pytest.approx(predicted["ts_s"], rel=0.05)
    assert measured["theta_max_deg"] == pytest.approx(predicted["theta_max_deg"], rel=0.05)
    assert measured["residual_swing_deg"] < 0.5 and result["goals"]["residual_swing_deg"]["below_0_5_deg"]


@pytest.mark.slow
def test_installed_cranegw_stop_during_commissioning_leaves_no_swing(tmp_path):
    import time

    sock = tmp_path / "gw.sock"
    # paced to 3 × real time: the stop must come while the load still swings free (the step lasts 10 s)
    with RunningDaemon(sock, Config(), tick_source="lockstep", plant=PLANT, lockstep_speed=3.0) as daemon:
        daemon.enable()
        proc = subprocess.Popen([str(BIN / "cranegw"), "commission", "--socket", str(sock), "--range", "-0.05", "1.0",
                                 "--yes", "--out", str(tmp_path / "out")], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 120
            while daemon.call(lambda: _swinging_free(daemon.daemon.gateway)
                              if daemon.daemon.gateway.commissioning is not None else False) is False:
                assert time.monotonic() < deadline and proc.poll() is None
                time.sleep(0.05)
            swinging = daemon.call(lambda: _swing_amplitude_deg(daemon))
            stop = subprocess.run([str(BIN / "cranegw"), "stop", "--socket", str(sock)], capture_output=True,
                                  text=True, timeout=60)
            assert stop.returncode == 0, stop.stderr
            _, err = proc.communicate(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == 1 and "stop: ended by the operator" in err, err
        assert daemon.state() == "HOLDING"
        assert swinging > 0.5 and daemon.call(lambda: _swing_amplitude_deg(daemon)) < 0.1


def test_a_law_takes_over_a_motion_bumpless_on_a_swinging_load():
    from cranegw.core.law import ControlLaw
    from cranegw.core.sensors import Measurement

    bare = ControlLaw(with_overrides(Config(), planner={"kind": "reference"}))
    bare.reset(0.0, (0.0,))
    bare.retarget((1.0,))
    period = Config().daemon.period_s
    t, swing = 0.0, math.radians(2.0)
    for _ in range(600):     # 3 s into the move, the load swinging 2° (and swinging back at 0.1 rad/s)
        t += period
        bare.update(t, [Measurement(bare.planner.setpoints[0].position, swing, -0.1)])
    x, v = bare.planner.setpoints[0].position, bare.planner.setpoints[0].velocity
    assert v > 0.1
    law = ControlLaw(with_overrides(Config(), planner={"kind": "sun-fang-measured"}))
    law.take_over(bare)
    assert law.planner.last_time == t and law.planner.reference.sample(t)[0][:2] == pytest.approx((x, v))
    law.update(t + period, [Measurement(x + v * period, swing, -0.1)])
    # no step in the planned position: the swing elimination starts from zero correction, only its rate λ·θ
    assert abs(law.planner.setpoints[0].position - (x + v * period)) < 0.001
    assert law.velocities == bare.velocities and law.velocities[0] > 0.1


def test_the_validation_move_is_refused_interference_and_ends_on_a_stop():
    async def scenario() -> tuple[dict, dict, dict, Any]:
        crane = LocalCrane(with_overrides(Config(), daemon={"tick_source": "lockstep"}), plant=PLANT)
        gateway = crane.daemon.gateway
        async with crane:
            while not gateway.ready():
                await asyncio.sleep(0.01)
            assert crane.request("enable")["ok"]
            bad = crane.request("commission", {"validate": 0.6, "speed": 1})
            assert crane.request("commission", {"validate": 0.6})["ok"]
            while gateway.last_tick < 2.0:
                await asyncio.sleep(0.01)
            move = crane.request("move", 0.2)
            stop = crane.request("stop")
            while gateway.state is not GatewayState.HOLDING:
                await asyncio.sleep(0.01)
            return bad, move, stop, gateway.status(crane.daemon.now())

    bad, move, stop, status = run(scenario())
    assert not bad["ok"] and "validate" in bad["error"]
    assert not move["ok"] and "the validation move runs" in move["error"]
    assert stop["ok"]
    result = status["validation"]
    assert result["ended"] and result["state"] == "failed" and "ended by the operator" in result["error"]
    assert result["metrics"] is None and result["config"]["crane.rope_length_m"] == Config().crane.rope_length_m


@pytest.mark.parametrize("name", ["paper.yaml", "hoist.yaml", "tuned-low-swing.yaml"])
def test_the_anti_sway_stops_law_damps_the_measured_swing_within_the_cap(name):
    from cranegw.config import axis_swing_gain, gain_bound
    from cranegw.gateway import Gateway

    cfg = load_config(ROOT / "config" / name)
    gateway = Gateway(cfg)
    configured = axis_swing_gain(cfg, "trolley")
    small = gateway._anti_sway_stop_config(0.001, 0.2)
    assert small.planner.kind == "sun-fang-measured" and small.planner.swing_gain == pytest.approx(configured)
    # λ·θ at most the speed left; never below (14)'s bound, whatever the schedule over rope lengths said
    large = gateway._anti_sway_stop_config(0.1, 0.2)
    assert large.planner.swing_gain == pytest.approx(min(configured, 2.0))
    huge = gateway._anti_sway_stop_config(1.0, 0.2)
    assert huge.planner.swing_gain == pytest.approx(1.05 * gain_bound(cfg.planner.swing_limit_deg))


def test_a_fault_ends_the_validation_move():
    async def scenario() -> dict:
        crane = LocalCrane(with_overrides(Config(), daemon={"tick_source": "lockstep"}), plant=PLANT)
        gateway = crane.daemon.gateway
        async with crane:
            while not gateway.ready():
                await asyncio.sleep(0.01)
            assert crane.request("enable")["ok"]
            assert crane.request("commission", {"validate": 0.6})["ok"]
            while gateway.last_tick < 1.0:
                await asyncio.sleep(0.01)
            assert crane.request("estop")["ok"]
            return gateway.status(crane.daemon.now())

    status = run(scenario())
    assert status["state"] == "FAULT"
    result = status["validation"]
    assert result["ended"] and result["state"] == "failed" and result["error"].startswith("fault: emergency stop")


HOIST_GATEWAY = with_overrides(Config(), hoist={"drive": "velocity"})


@pytest.mark.slow
@pytest.mark.parametrize("offset", [0.1, 0.0])
def test_a_crane_with_a_hoist_gives_its_hook_offset_over_hoist_positions(offset):
    plant = with_overrides(HOIST_GATEWAY, crane={"hook_offset_m": offset, "payload_mass_kg": 1.45})
    records: list[dict] = []

    async def scenario() -> dict:
        crane = LocalCrane(with_overrides(HOIST_GATEWAY, daemon={"tick_source": "lockstep"}), plant=plant)
        crane.daemon.on_tick.append(records.append)
        gateway = crane.daemon.gateway
        async with crane:
            while not gateway.ready():
                await asyncio.sleep(0.01)
            assert crane.request("enable")["ok"]
            assert crane.request("commission", {"range": RANGE, "speed_cap": 0.8})["ok"]
            while gateway.commissioning is not None:
                await asyncio.sleep(0.01)
            return gateway.commissioned

    status = run(scenario())
    assert status["state"] == "done", status["error"]
    found = status["identified"]["crane.hook_offset_m"]
    assert found["value"] == pytest.approx(offset, abs=0.003)
    assert "crane.rope_length_m" not in status["identified"]      # the hoist encoder gives the rope
    ropes = [p["rope_m"] for p in status["hoist"]]
    shortest, longest = HOIST_GATEWAY.hoist.rope_length_min_m, HOIST_GATEWAY.hoist.rope_length_max_m
    assert len(set(round(r, 2) for r in ropes)) == 4 and all(shortest <= r <= longest for r in ropes)
    assert max(ropes) - min(ropes) > 0.5 * (longest - shortest)
    for p in status["hoist"]:
        assert p["l_eff_m"] - p["rope_m"] == pytest.approx(offset, abs=0.005)
    # the trolley is held while the hoist moves, and every motion stays in the range
    hoisting = [r for r in records if abs(r.get("hoist_speed_demand_m_s", 0.0)) > 0.0]
    assert hoisting and all(abs(r["planned_velocity_m_s"]) < 1e-9 for r in hoisting)
    assert all(RANGE[0] - 0.02 <= r["trolley_position_m"] <= RANGE[1] + 0.02 for r in records)


@pytest.mark.slow
@pytest.mark.parametrize("protocol", ["dbc", "canopen"])
def test_installed_demo_commission_finds_the_hook_offset_of_a_crane_with_a_hoist(tmp_path, protocol):
    plant = ROOT / "config" / "plants" / "lab-hoist.yaml"
    out = subprocess.run([str(BIN / "cranegw"), "demo", "--commission", "--config",
                          str(ROOT / "config" / "canopen-hoist.yaml"), "--plant", str(plant), "--protocol", protocol,
                          "--range", "-0.05", "1.0", "--json", "--log-dir", str(tmp_path)],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["protocol"] == protocol
    offset = result["identified"]["crane.hook_offset_m"]
    assert offset["true"] == load_config(plant).crane.hook_offset_m == 0.1
    assert abs(offset["error"]) < 0.003 and offset["goal"]["met"]
    assert "crane.rope_length_m" not in result["identified"]
    written = yaml.safe_load(Path(result["files"]["config"]).read_text())
    assert written["crane"]["hook_offset_m"] == pytest.approx(0.1, abs=0.003)
    base = load_config(ROOT / "config" / "canopen-hoist.yaml").crane.rope_length_m
    assert load_config(result["files"]["config"]).crane.rope_length_m == base     # the start rope: not l_eff
