"""The fault-injection suite on the pure cores: gateway and simulated drive wired frame by frame (no bus).

Each test states the pass criterion of issue 6 it checks. Deterministic: time is passed in.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from cranegw.config import Config, load_config, with_overrides
from cranegw.gateway import Gateway, GatewayState
from cranegw.gateway.gateway import error_frame_reason
from cranegw.gateway.swingloss import SwingModel
from cranegw.protocol.e2e import E2EStatus
from devtools.harness import RecordingRig as CoreRig
from sim_drive.faults import CAN_ERR_BUSOFF, Fault, FaultInjector, parse_fault

PERIOD = 0.005
DEADLINE = 3 * PERIOD
WATCHDOG_PERIODS = Config().sim.watchdog_periods


def _moving_rig(planner: str | None = None, cfg: Config | None = None, t0: float = 0.0,
                after_s: float = 1.0) -> CoreRig:
    rig = CoreRig(cfg, planner, t0)
    rig.start_move(0.6)
    rig.run(after_s)
    assert rig.state is GatewayState.MOVING
    return rig


def _first_fault_record(rig: CoreRig) -> dict:
    return next(r for r in rig.records if r["state"] == "FAULT")


# ---- freshness ---------------------------------------------------------------------------------------

def test_encoder_stops_20_ms_force_zero_within_one_tick_after_the_15_ms_deadline_latched_and_logged():
    rig = _moving_rig()
    last_good = rig.t - rig.period      # the encoder frame of the last step was the last one delivered
    rig.inject("stop", role="encoder", duration=0.020)
    rig.run(0.1)
    fault = _first_fault_record(rig)
    assert DEADLINE < fault["time_s"] - last_good <= DEADLINE + PERIOD + 1e-9
    assert fault["force_n"] == 0.0 and fault["enable"] is False
    assert any("encoder: no valid frame" in m for m in rig.faults_logged())
    rig.run(1.0)                          # the encoder is back after 20 ms: the fault stays latched
    assert rig.state is GatewayState.FAULT
    assert all(r["force_n"] == 0.0 for r in rig.records if r["time_s"] >= fault["time_s"])
    assert rig.drive.force == 0.0


def test_drive_status_stops_faults_after_the_deadline():
    rig = _moving_rig()
    last_good = rig.t - rig.period
    rig.inject("stop", role="status")
    rig.run(0.1)
    fault = _first_fault_record(rig)
    assert DEADLINE < fault["time_s"] - last_good <= DEADLINE + PERIOD + 1e-9
    assert rig.faults_logged()[0].startswith("drive status: no valid frame")


def test_deadlines_follow_the_clock_passed_in_whatever_its_origin():
    # a monotonic clock may start anywhere; the core never reads a clock of its own (no wall clock)
    a, b = _moving_rig(t0=0.0), _moving_rig(t0=123456.789)
    for rig in (a, b):
        rig.inject("stop", role="encoder", duration=0.020)
        rig.run(0.1)
    assert _first_fault_record(a)["tick"] == _first_fault_record(b)["tick"]


def test_a_stalled_control_loop_faults_and_never_resumes_by_itself():
    rig = _moving_rig()
    rig.k += round(0.030 / PERIOD)        # the loop was blocked for 30 ms: the next tick comes that much later
    rig.step()
    assert rig.state is GatewayState.FAULT
    assert any("control loop stalled" in m for m in rig.faults_logged())
    rig.run(1.0)
    assert rig.state is GatewayState.FAULT and rig.records[-1]["enable"] is False


# ---- end-to-end protection -----------------------------------------------------------------------------

def test_a_repeated_frame_is_classified_repeated_and_ignored():
    rig = _moving_rig()
    rig.inject("repeat", role="encoder")
    rig.run(0.5)
    assert rig.statuses("encoder").count("repeated") == 1
    assert rig.state is GatewayState.MOVING
    assert rig.gw.protocol.receiver("encoder").counts[E2EStatus.REPEATED] == 1


def test_one_dropped_frame_is_tolerated():
    rig = _moving_rig()
    rig.inject("drop", role="encoder", count=1)
    rig.run(0.5)
    assert "some_lost" in rig.statuses("encoder")
    assert rig.state is GatewayState.MOVING


def test_three_dropped_frames_in_a_row_fault():
    rig = _moving_rig()
    rig.inject("drop", role="encoder", count=3)
    rig.run(0.1)
    assert rig.state is GatewayState.FAULT
    assert rig.faults_logged()


def test_a_bit_flip_is_a_counted_crc_reject_and_a_burst_faults():
    rig = _moving_rig()
    rig.inject("flip", role="encoder", count=1)
    rig.run(0.5)
    e2e = rig.gw.protocol.receiver("encoder")
    assert rig.statuses("encoder").count("crc_error") == 1
    assert rig.gw.frames_rejected == 1 and e2e.counts[E2EStatus.CRC_ERROR] == 1
    assert rig.state is GatewayState.MOVING
    rig.inject("flip", role="encoder", count=3)
    rig.run(0.1)
    assert rig.state is GatewayState.FAULT
    assert any("crc_error" in m for m in rig.faults_logged())


def test_a_frozen_sensor_repeats_its_counter_and_faults():
    rig = _moving_rig()
    rig.inject("freeze", role="swing", duration=1.0)
    rig.run(0.1)
    assert rig.state is GatewayState.FAULT
    assert any("swing" in m and "repeated" in m for m in rig.faults_logged())


def test_masquerade_faults():
    rig = _moving_rig()
    rig.inject("masquerade")
    rig.step()
    assert rig.state is GatewayState.FAULT
    assert any("masquerade" in m for m in rig.faults_logged())


def test_a_flood_of_random_ids_is_ignored():
    rig = _moving_rig()
    rig.inject("flood", count=20, duration=1.0)
    rig.run(1.0)
    assert rig.faults.injected["flood"] == 20 * 200
    assert rig.state is GatewayState.MOVING


def test_a_late_frame_is_caught_by_its_age_not_its_counter():
    rig = _moving_rig()
    rig.inject("delay", role="encoder", delay=0.030, duration=1.0)
    rig.run(0.1)
    assert rig.state is GatewayState.FAULT
    assert any("encoder: no valid frame" in m for m in rig.faults_logged())


# ---- bus errors and send failures ------------------------------------------------------------------------

def test_error_frame_faults_with_its_class():
    rig = _moving_rig()
    rig.inject("error_frame")
    rig.step()
    assert rig.state is GatewayState.FAULT
    assert rig.faults_logged() == ["CAN error frame: protocol violation, bus error"]


def test_bus_off_faults_and_after_recovery_nothing_moves_until_reset_and_enable():
    rig = _moving_rig()
    rig.inject("bus_off", duration=0.2)
    rig.step()
    assert rig.state is GatewayState.FAULT and "bus-off" in rig.faults_logged()[0]
    rig.run(0.05)
    assert not rig.request("reset")["ok"]            # the drive is silent: the cause is still there
    rig.run(1.0)                                       # the bus recovered 0.8 s ago
    assert rig.state is GatewayState.FAULT
    x = rig.drive.model.trolley_position
    rig.run(0.5)
    assert rig.drive.force == 0.0 and abs(rig.drive.model.trolley_position - x) < 1e-4
    assert rig.request("reset")["ok"] and rig.state is GatewayState.DISABLED
    rig.run(0.5)
    assert rig.drive.force == 0.0 and rig.state is GatewayState.DISABLED
    assert rig.request("enable")["ok"]
    assert rig.gw.axis.target == pytest.approx(rig.gw.inputs["encoder"].values["position_m"])


@pytest.mark.parametrize(("limit", "failures", "faulted"), [(1, 1, True), (3, 2, False), (3, 3, True)])
def test_send_failures_in_a_row_fault_after_send_fault_after(limit, failures, faulted):
    rig = _moving_rig(cfg=with_overrides(Config(), daemon={"send_fault_after": limit}))
    for _ in range(failures):
        rig.gw.on_send_failure(rig.t, "send 0x010 failed: Transmit buffer full")
        rig.step()
    assert (rig.state is GatewayState.FAULT) is faulted
    rig.gw.on_sent()
    rig.gw.on_send_failure(rig.t, "once more")
    assert (rig.state is GatewayState.FAULT) is (faulted or limit == 1)


def test_each_tick_sends_a_fresh_command_so_a_failed_one_is_never_sent_later():
    rig = CoreRig()
    gw = rig.gw
    for arbitration_id, data in rig.drive.output_frames(0.0):     # the drive's status is in: commands go out
        gw.on_frame(0.0, arbitration_id, data)
    first, second = gw.tick(0.0)[0][0].arbitration_id, gw.tick(PERIOD)[0][0].arbitration_id
    frames = [gw.tick(PERIOD * k)[0][0] for k in (2, 3)]
    counters = [gw.protocol.codec.decode(f.arbitration_id, f.data).counter for f in frames]
    assert first == second == frames[0].arbitration_id and counters == [2, 3]


# ---- plausibility ------------------------------------------------------------------------------------

def _gateway_with_encoder(x0: float) -> tuple[Gateway, int]:
    gw = Gateway(Config())
    gw.on_frame(0.0, *gw.protocol.codec.encode("encoder", {"trolley_position_m": x0}, 0))
    return gw, 1


@pytest.mark.parametrize(("step_m", "faulted"), [(0.0070, False), (0.0100, True)])
def test_an_encoder_step_beyond_the_top_speed_faults(step_m, faulted):
    gw, counter = _gateway_with_encoder(0.3)
    gw.on_frame(PERIOD, *gw.protocol.codec.encode("encoder", {"trolley_position_m": 0.3 + step_m}, counter))
    assert (gw.state is GatewayState.FAULT) is faulted   # 1.5 m/s × 5 ms = 7.5 mm (+ 3 counts)


def test_a_swing_angle_beyond_the_physical_limit_faults():
    gw = Gateway(Config())
    gw.on_frame(0.0, *gw.protocol.codec.encode("swing", {"swing_angle_rad": math.radians(31.0),
                                                       "swing_rate_rad_s": 0.0}, 0))
    assert gw.state is GatewayState.FAULT and "physical limit" in gw.fault


def test_a_position_outside_the_travel_limits_faults():
    gw, _ = _gateway_with_encoder(2.5)
    assert gw.state is GatewayState.FAULT and "travel limits" in gw.fault


def test_a_position_just_past_a_limit_is_a_trolley_settling_on_a_target_there():
    overrun = Config().limits.travel_overrun_m
    gw, _ = _gateway_with_encoder(2.0 + 0.9 * overrun)
    assert gw.state is not GatewayState.FAULT, gw.fault
    gw, _ = _gateway_with_encoder(2.0 + 1.5 * overrun)
    assert gw.state is GatewayState.FAULT and "by more than limits.travel_overrun_m = 5 mm" in gw.fault


def test_a_move_to_the_travel_limit_that_lifts_the_rope_arrives_without_a_fault():
    # the hoist's positioning correction settles the trolley from a few µm past its target
    rig = CoreRig(with_overrides(load_config(Path(__file__).parents[1] / "config" / "hoist.yaml"), zones=[]))
    rig.run(0.05)
    assert rig.request("enable")["ok"]
    rig.run(0.1)
    assert rig.request("move", {"trolley": 2.0, "hoist": 0.3})["ok"]
    furthest = 0.0
    for _ in range(round(15.0 / rig.period)):
        rig.step()
        furthest = max(furthest, rig.drive.model.trolley_position)
    assert rig.gw.state is GatewayState.HOLDING, rig.gw.fault
    assert 2.0 < furthest < 2.0 + rig.cfg.limits.travel_overrun_m


# ---- swing-sensor loss (requirement 8) ----------------------------------------------------------------------

def _sensor_events(rig: CoreRig) -> list[str]:
    return [e.message for e in rig.events if e.kind == "sensor"]


def test_swing_sensor_loss_with_reaction_stop_is_a_controlled_stop_not_a_fault():
    rig = _moving_rig("sun-fang-measured", after_s=2.0)
    rig.inject("stop", role="swing")
    rig.run(0.05)
    assert rig.state is GatewayState.MOVING and rig.gw.swing_loss.reason
    assert any("swing sensor lost" in m and "controlled stop" in m for m in _sensor_events(rig))
    stop_at = rig.gw.axis.target
    assert stop_at < 0.6
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 20.0)
    assert abs(rig.drive.model.trolley_position - stop_at) < 1e-3
    assert max(abs(r["swing_angle_rad"]) for r in rig.records) < math.radians(2.0)
    assert all(r["swing_model"] for r in rig.records[-100:])
    assert not rig.request("move", 0.6)["ok"]
    assert not rig.request("reset")["ok"]          # the sensor is still missing
    rig.faults.clear()
    rig.run(0.05)
    assert rig.request("reset")["ok"] and rig.gw.swing_loss.reason is None
    assert rig.request("move", 0.6)["ok"]
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 20.0)
    assert abs(rig.drive.model.trolley_position - 0.6) < 1e-3


def test_swing_sensor_loss_with_reaction_fallback_finishes_the_move_then_limits_the_speed():
    cfg = with_overrides(Config(), daemon={"swing_loss_reaction": "fallback", "swing_loss_speed_m_s": 0.1})
    rig = _moving_rig("sun-fang-measured", cfg, after_s=1.0)
    rig.inject("stop", role="swing")
    rig.run(0.05)
    assert rig.state is GatewayState.MOVING and rig.faults_logged() == []
    assert any("model swing" in m for m in _sensor_events(rig))
    assert not rig.request("move", 1.0)["ok"]       # not while this move lasts
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 20.0)
    assert abs(rig.drive.model.trolley_position - 0.6) < 1e-3
    start = len(rig.records)
    assert rig.request("move", 1.0)["ok"] and rig.gw.swing_loss.speed_limit == 0.1
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 40.0)
    assert abs(rig.drive.model.trolley_position - 1.0) < 1e-3
    assert max(abs(r["planned_velocity_m_s"]) for r in rig.records[start:]) <= 0.1 + 0.005
    assert max(abs(th) for _, _, th in rig.drive_trace[start:]) < math.radians(2.0)   # the real payload
    assert abs(rig.drive.model.swing_angle) < math.radians(0.5)


def test_swing_sensor_loss_does_not_matter_to_the_model_planner():
    rig = _moving_rig("sun-fang")
    rig.inject("stop", role="swing")
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 20.0)
    assert rig.gw.swing_loss.reason is None and _sensor_events(rig) == []


def test_the_swing_model_is_the_pendulum():
    model = SwingModel(0.75, 9.8)
    model.start(0.0, (0.05,), (0.0,))
    period = 2 * math.pi * math.sqrt(0.75 / 9.8)
    (theta,), _ = model.step(period, (0.0,))
    assert theta == pytest.approx(0.05, abs=2e-4)   # small amplitude: one period later it is back
    model.start(0.0, (0.0,), (0.0,))
    model.step(0.01, (1.0,))
    assert model.swing_angles[0] < 0.0                # accelerating towards +x swings the payload back


def test_the_two_axis_swing_model_is_the_2d_pendulum_in_each_direction():
    planar = SwingModel(0.75, 9.8, axes=2)
    planar.start(0.0, (0.05, 0.0), (0.0, 0.0))
    single = SwingModel(0.75, 9.8)
    single.start(0.0, (0.05,), (0.0,))
    for k in range(1, 200):
        (x, y), _ = planar.step(k * 0.005, (0.3, 0.0))
        (s,), _ = single.step(k * 0.005, (0.3,))
    assert x == pytest.approx(s, abs=1e-12) and y == 0.0
    planar.start(0.0, (0.0, 0.0), (0.0, 0.0))
    planar.step(0.01, (0.0, 1.0))
    assert planar.swing_angles[1] < 0.0 and planar.swing_angles[0] == 0.0


# ---- heartbeats and the drive's watchdog -----------------------------------------------------------------------

@pytest.mark.parametrize(("periods", "limit_s"), [(None, 0.075), (3.0, 0.150)])
def test_the_gateway_faults_when_the_drive_heartbeat_stops_for_1_5_periods(periods, limit_s):
    cfg = Config() if periods is None else with_overrides(Config(), daemon={"drive_heartbeat_timeout_periods": periods})
    rig = _moving_rig(cfg=cfg)
    last = rig.gw.inputs["drive_heartbeat"].received_at
    rig.inject("stop", role="drive_heartbeat")
    rig.run(0.3)
    fault = _first_fault_record(rig)
    assert limit_s < fault["time_s"] - last <= limit_s + PERIOD + 1e-9
    assert "drive heartbeat" in rig.faults_logged()[0]


@pytest.mark.parametrize(("periods", "limit_s"), [(None, 0.075), (3.0, 0.150)])
def test_the_drive_trips_when_the_gateway_heartbeat_stops_for_1_5_periods(periods, limit_s):
    cfg = Config() if periods is None else with_overrides(Config(), sim={"gateway_heartbeat_timeout_periods": periods})
    rig = _moving_rig(cfg=cfg)
    rig.block_heartbeat = True
    last = rig.drive.last_heartbeat_at
    assert rig.run_until(lambda: rig.drive.state == "FAULT", 0.5)
    assert limit_s < rig.drive.t - last <= limit_s + PERIOD + 1e-9
    assert rig.drive.fault_code == "COMMAND_TIMEOUT" and rig.drive.force == 0.0
    rig.step()
    assert rig.state is GatewayState.FAULT and "drive reports FAULT" in rig.faults_logged()[0]


def test_a_drive_that_stops_answering_commands_zeroes_force_within_4_periods_and_the_gateway_faults():
    rig = _moving_rig()
    last_command = rig.drive.last_command_at
    rig.inject("mute")
    rig.run(0.1)
    zero_at = next(t for t, force, _ in rig.drive_trace if t > last_command and force == 0.0)
    assert zero_at - last_command <= (WATCHDOG_PERIODS + 1) * PERIOD + 1e-9
    assert rig.drive.fault_code == "COMMAND_TIMEOUT"
    assert rig.state is GatewayState.FAULT


def test_reset_never_resumes_motion():
    rig = _moving_rig()
    rig.request("estop")
    rig.run(0.5)
    assert rig.request("reset")["ok"] and rig.state is GatewayState.DISABLED
    rig.run(0.5)
    assert rig.records[-1]["enable"] is False and rig.drive.force == 0.0
    x = rig.gw.inputs["encoder"].values["position_m"]
    assert rig.request("enable")["ok"] and rig.gw.axis.target == pytest.approx(x)
    rig.run(1.0)
    assert rig.state is GatewayState.HOLDING and abs(rig.drive.model.trolley_position - x) < 2e-3


# ---- the fault injector itself -------------------------------------------------------------------------------

def test_fault_specs_parse_and_bad_ones_are_refused():
    f = parse_fault("stop:role=encoder,at=2,duration=0.02")
    assert (f.kind, f.role, f.at, f.duration) == ("stop", "encoder", 2.0, 0.02)
    for bad in ("melt", "drop:role=motor", "drop:count=-1", "drop:count=1.5", "flip:bits=0", "stop:duration=nan",
                "drop:speed=3", "drop:count"):
        with pytest.raises(ValueError):
            parse_fault(bad)


def test_bus_off_is_silence_between_a_bus_off_and_a_restarted_error_frame():
    injector = FaultInjector(CoreRig().drive.codec)
    injector.add(Fault("bus_off", duration=0.01), 0.0)
    frames = [(0x100, bytes(6))]
    out = [injector.transform(t, frames) for t in (0.0, 0.005, 0.010, 0.015)]
    assert [len(o) for o in out] == [1, 0, 2, 1]
    assert out[0][0].is_error_frame and error_frame_reason(out[0][0].arbitration_id) == "bus-off"
    assert out[2][0].is_error_frame and out[0][0].arbitration_id == CAN_ERR_BUSOFF
    assert error_frame_reason(out[2][0].arbitration_id) == "controller restarted"


def test_a_target_names_its_axis_or_is_a_bare_number_on_a_one_axis_crane():
    rig = CoreRig()
    rig.start_move(0.3)
    assert rig.request("move", {"trolley": 0.4})["ok"] and rig.gw.axis.target == 0.4
    reply = rig.request("move", {"bridge": 0.4})
    assert not reply["ok"] and "target must name the axes trolley; unknown: bridge; missing: trolley" in reply["error"]
    assert not rig.request("move", {"trolley": float("nan")})["ok"] and rig.gw.axis.target == 0.4
