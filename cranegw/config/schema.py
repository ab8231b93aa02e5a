"""The configuration schema: every key, its unit, default and bound, in one place.

The defaults are the paper's crane and gains (Sun & Fang 2013, eq. 46), so `cranegw run` without
`--config` drives the paper's laboratory crane. `config/paper.yaml` states the same values explicitly.
The checks (types, bounds, cross-checks) are in `cranegw.config.loading`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

PACKAGE_DATA = Path(__file__).resolve().parents[1] / "data"
DEFAULT_DBC = PACKAGE_DATA / "cranegw.dbc"
EDS_DIR = PACKAGE_DATA / "canopen"


def _key(default: Any, doc: str, unit: str = "", lo: float | None = None, hi: float | None = None,
         lo_open: bool = False, choices: tuple[str, ...] | None = None, entries: type | None = None,
         legacy: dict | None = None, items: type | None = None) -> Any:
    """A schema field: default, meaning, unit and bounds (inclusive unless `lo_open`); `entries`: a mapping of
    `choices` → sections of that dataclass; `items`: a list of sections of that dataclass; `legacy` maps values
    an older schema allowed (e.g. a boolean) to the choice they now read as."""
    meta = {"doc": doc, "unit": unit, "lo": lo, "hi": hi, "lo_open": lo_open, "choices": choices, "entries": entries,
            "legacy": legacy, "items": items}
    if isinstance(default, (dict, list)):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class CraneConfig:
    """The crane as the planner and controller believe it (and the simulated plant, unless overridden)."""

    trolley_mass_kg: float = _key(7.0, "trolley mass M", "kg", 0.01, 1e6, lo_open=True)
    payload_mass_kg: float = _key(1.025, "payload mass m", "kg", 0.0, 1e6, lo_open=True)
    rope_length_m: float = _key(0.75, "rope length l", "m", 0.05, 100.0)
    suspension_height_m: float = _key(2.0, "height of the rope's suspension point on the trolley above the floor: "
                                      "the hook hangs at z = this − l (no-go zones, docs/ZONES.md); with zones it must "
                                      "exceed the longest rope", "m", 0.05, 1000.0)
    gravity_m_s2: float = _key(9.8, "gravitational acceleration g", "m/s²", 9.7, 9.9)
    rated_load_kg: float | None = _key(None, "the hoist's rated load, the reference of the ISO 4301 load spectrum "
                                       "(default: payload_mass_kg)", "kg", 0.0, 1e6, lo_open=True)
    friction_coulomb_n: float = _key(4.4, "girder friction fr0 in fr = fr0·tanh(ẋ/ξ) − kr·|ẋ|·ẋ", "N", 0.0, 1e5)
    friction_xi_m_s: float = _key(0.01, "friction smoothing speed ξ", "m/s", 1e-5, 10.0)
    friction_kr_n_s2_m2: float = _key(0.5, "friction speed coefficient kr", "N·s²/m²", -1e4, 1e4)
    hook_mass_kg: float = _key(0.0, "the simulated plant only: the hook's mass at the rope's end, with the payload on "
                               "its rigging below it (a double pendulum, when rigging_length_m > 0)", "kg", 0.0, 1e6)
    rigging_length_m: float = _key(0.0, "the simulated plant only: the rigging from the hook to the payload (0: a "
                                   "single pendulum, the payload at the rope's end)", "m", 0.0, 100.0)
    hook_offset_m: float = _key(0.0, "on a crane with a hoist: the hook and rigging below the rope's end, so that "
                                "the pendulum's length is the hoist's rope length plus this (what the planners read; "
                                "from a plant config, the simulated plant's; `cranegw commission` identifies it)",
                                "m", 0.0, 10.0)
    swing_sensor_zero_deg: float = _key(0.0, "the swing sensor's reading with the payload hanging still, subtracted "
                                        "from every reading of θ (the gateway's own: never the plant's; `cranegw "
                                        "commission` identifies it)", "°", -10.0, 10.0)


@dataclass(frozen=True)
class ReferenceConfig:
    """The S-shaped positioning reference (47), from (k1, k2) or from the bounds (kv, ka)."""

    k1_per_s: float = _key(1.2, "k1 = 2·ka/kv (ignored when kv and ka are given)", "1/s", 0.0, 100.0, lo_open=True)
    k2_per_m: float = _key(0.48, "k2 = 2·ka/kv² (ignored when kv and ka are given)", "1/m", 0.0, 1e3, lo_open=True)
    epsilon: float = _key(3.5, "time shift ε of (47): the start lies ε/k1 before the acceleration peak",
                          "", 0.5, 50.0)
    kv_m_s: float | None = _key(None, "velocity bound kv; with ka_m_s2 replaces k1, k2", "m/s", 0.0, 20.0,
                                lo_open=True)
    ka_m_s2: float | None = _key(None, "acceleration bound ka; with kv_m_s replaces k1, k2", "m/s²", 0.0,
                                 20.0, lo_open=True)



PLANNERS = ("reference", "sun-fang", "sun-fang-measured", "zv", "zvd", "min-time")


@dataclass(frozen=True)
class MinTimeConfig:
    """The minimum-time trajectory of one fixed move (written by `python -m bench.bound --write`)."""

    move_m: float = _key(0.0, "length of the one move the trajectory makes (either direction, from rest)", "m",
                         0.0, 1e4)
    step_s: float = _key(0.005, "time step of the jerk profile", "s", 1e-4, 1.0)
    jerk_m_s3: tuple = _key((), "trolley jerk in each step, from rest to rest with no residual swing (the "
                            "linearised pendulum (4))", "m/s³", -1e4, 1e4)


@dataclass(frozen=True)
class PlannerConfig:
    kind: str = _key("sun-fang", "trajectory planner", choices=PLANNERS)
    swing_gain: float = _key(8.0, "swing-elimination gain λ of (9); must satisfy (14): λ > 1/cos(swing_limit)",
                             "m/(s·rad)", 0.0, 1000.0, lo_open=True)
    swing_damping: float | None = _key(
        None, "damping ratio ζ of the swing-elimination loop; when given, λ = 2ζ·√(g·l) with the rope length l "
        "replaces swing_gain (the gain check (14) then holds over the rope range)", "", 0.0, 100.0, lo_open=True)
    swing_limit_deg: float = _key(10.0, "largest swing amplitude θmax assumed by the gain check (14)", "°",
                                  0.0, 80.0, lo_open=True)
    substeps: int = _key(1, "RK4 sub-steps of the pendulum model (6) per control period", "", 1, 100)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    swing_rate_filter_s: float = _key(0.01, "sun-fang-measured: time constant of the measured swing-rate filter",
                                      "s", 0.0, 1.0)
    swing_angle_filter_s: float = _key(1.0, "sun-fang-measured: time constant with which the swing angle fused "
                                       "with the integral of the swing rate follows the angle sensor (0: the "
                                       "measured angle as it is)", "s", 0.0, 100.0)
    invariant_filter_s: float = _key(1.5, "sun-fang-measured: time constant with which the position offset "
                                     "left by unmodelled swing is returned to the target", "s", 0.05, 100.0)
    swing_gain_schedule: str = _key(
        "sqrt", "while the rope length l changes (hoist.drive not none): sqrt = λ ∝ √(l), which keeps the damping "
        "ratio λ/(2·√(g·l)) of the swing loop; fixed = λ as configured at every length (swing_damping ζ given: "
        "λ = 2ζ·√(g·l) at every length either way)", choices=("sqrt", "fixed"))
    hoist_correction_filter_s: float = _key(
        0.3, "while hoisting: time constant with which the position offset that a changing rope leaves in "
        "λ∫θ is taken out of the plan (docs/HOISTING.md)", "s", 0.01, 100.0)
    settle_tolerance_m: float = _key(0.001, "a move is settled when |x − target| is within this", "m",
                                     1e-6, 1.0)
    settle_swing_deg: float = _key(0.5, "… and |θ| is within this", "°", 0.0, 10.0)
    min_time: MinTimeConfig = field(default_factory=MinTimeConfig)
    start_swing_limit_deg: float | None = _key(
        None, "an automatic move is refused to start while the measured swing exceeds this (none: no check)", "°",
        0.0, 45.0, lo_open=True)
    start_with_swing: bool = _key(
        False, "sun-fang-measured only: start a move whatever the swing (the planner damps the measured swing); "
        "start_swing_limit_deg is then not checked")
    growing_swing_periods: int | None = _key(
        None, "the swing's deviation from the plan growing for this many pendulum periods in a row → controlled stop "
        "and an event (none: no monitor)", "", 1, 100)
    growing_swing_floor_deg: float = _key(0.5, "… counted only once the deviation's peak in a period exceeds this",
                                          "°", 0.0, 45.0)


@dataclass(frozen=True)
class ControllerConfig:
    """Fa = −kp·e − kd·ė + fr0·tanh(v/ξ) − kr·|v|·v (+ feed-forward), saturated to force_limit_n."""

    kp_n_m: float = _key(250.0, "proportional gain kp", "N/m", 0.0, 1e7)
    kd_n_s_m: float = _key(30.0, "derivative gain kd", "N·s/m", 0.0, 1e6)
    friction_compensation: str = _key(
        "planned", "friction feed-forward fr0·tanh(v/ξ) − kr·|v|·v on: planned = the planned velocity ẋc (no "
        "force chatter at standstill); measured = the measured velocity (the paper's law, Table I); off = none. "
        "true/false (before issue 18) read as measured/off", choices=("planned", "measured", "off"),
        legacy={True: "measured", False: "off"})
    acceleration_feedforward: str = _key(
        "auto", "add (M + m)·ẍc: auto = off for the paper's open-loop planners (paper-faithful), on for "
        "sun-fang-measured, whose swing feedback through the trolley is unstable at λ = 8 without it",
        choices=("auto", "on", "off"))
    velocity_estimator: str = _key(
        "observer", "trolley velocity from the encoder: observer = kinematic observer driven by the planned "
        "acceleration; difference = filtered difference (the paper's experiment)", choices=("observer", "difference"))
    velocity_observer_rad_s: float = _key(20.0, "observer: bandwidth (double pole) of the velocity observer",
                                          "rad/s", 0.0, 1000.0, lo_open=True)
    velocity_filter_s: float = _key(0.01, "difference: time constant of the filtered difference of encoder "
                                    "positions", "s", 0.0, 1.0)
    force_limit_n: float = _key(60.0, "drive force limit; commands are saturated to ±this", "N", 0.0, 1e6,
                                lo_open=True)


@dataclass(frozen=True)
class LimitsConfig:
    travel_min_m: float = _key(-0.1, "soft travel limit, lower end: targets and positions below are refused",
                               "m", -1e4, 1e4)
    travel_max_m: float = _key(2.0, "soft travel limit, upper end", "m", -1e4, 1e4)
    travel_overrun_m: float = _key(0.005, "how far a position may lie past a soft travel limit before it faults: a "
                                   "target may lie on the limit, and the trolley settles onto it from a little "
                                   "past it (the hoisting planners' overshoot, about 1 mm on the lab crane)", "m",
                                   0.0, 10.0)
    max_speed_m_s: float = _key(1.5, "physical top speed: an encoder step implying more is implausible", "m/s",
                                0.0, 100.0, lo_open=True)
    swing_max_deg: float = _key(30.0, "physical swing limit: a larger measured angle is implausible", "°",
                                0.0, 89.0, lo_open=True)
    rated_speed_m_s: float = _key(0.3, "rated travel speed: manual mode's full deflection (±1) asks for this",
                                  "m/s", 0.0, 100.0, lo_open=True)
    zone_tolerance_m: float = _key(0.01, "anticollision: how far the measured load may lie inside a zone's margin "
                                   "before the crane stops, for the sensors' noise and quantisation (docs/ZONES.md)",
                                   "m", 0.0, 10.0)


@dataclass(frozen=True)
class ManualConfig:
    """Manual mode (OPC 40020 MANUAL): the operator's speed demand, shaped and damped (docs/CONTROL.md)."""

    master_switch: bool = _key(False, "the operator's master switch is on the bus (dbc: the MasterSwitch frame; "
                               "canopen: a CiA 401 node, canopen.master_switch) and "
                               "drives the crane in manual mode")
    command_timeout_s: float = _key(0.3, "deadman: a speed command not refreshed within this is void, and the crane "
                                    "makes a controlled anti-sway stop", "s", 0.01, 10.0)
    accel_m_s2: float = _key(0.5, "acceleration bound of the manual reference", "m/s²", 0.0, 20.0, lo_open=True)
    jerk_m_s3: float = _key(2.0, "jerk bound of the manual reference", "m/s³", 0.0, 1000.0, lo_open=True)
    bypass_speed_fraction: float = _key(0.25, "while the anti-sway is bypassed (BYPASS_ON): manual speeds and "
                                        "automatic moves at most this fraction of the rated speed", "", 0.0, 1.0,
                                        lo_open=True)
    limit_margin_m: float = _key(0.002, "the manual reference stops this far inside a soft travel limit: room for the "
                                 "trolley's following error", "m", 0.0, 10.0)


@dataclass(frozen=True)
class SensorConfig:
    """What the simulated drive's sensors deliver (and what `simulate` feeds the planner)."""

    encoder_resolution_m: float = _key(1e-5, "encoder quantum (one count)", "m", 1e-9, 0.01)
    angle_resolution_deg: float = _key(0.01, "swing-angle sensor quantum", "°", 1e-6, 1.0)
    rate_resolution_rad_s: float = _key(1e-4, "swing-rate quantum (when the frame mapping has a swing rate; "
                                        "without one the gateway differentiates the angle)", "rad/s", 1e-7, 1.0)
    position_noise_m: float = _key(0.0, "encoder noise, standard deviation", "m", 0.0, 0.01)
    angle_noise_deg: float = _key(0.0, "swing-angle noise, standard deviation", "°", 0.0, 5.0)
    angle_offset_deg: float = _key(0.0, "swing-angle sensor zero offset: what it reads with the payload hanging "
                                   "still (θx only)", "°", -10.0, 10.0)
    latency_s: float = _key(0.0, "sensor latency (delivered this much after sampling)", "s", 0.0, 0.1)
    noise_seed: int = _key(1, "seed of the sensor-noise generator (runs are reproducible)", "", 0, 2**32 - 1)
    rope_length_resolution_m: float = _key(1e-4, "hoist encoder quantum: one count of the rope length", "m",
                                           1e-9, 0.01)


@dataclass(frozen=True)
class SimConfig:
    """The simulated plant: the physical crane, which may differ from what the planner believes."""

    rope_length_m: float | None = _key(None, "actual rope length (default: crane.rope_length_m)", "m",
                                       0.05, 100.0)
    payload_mass_kg: float | None = _key(None, "actual payload mass (default: crane.payload_mass_kg)", "kg",
                                         0.0, 1e6, lo_open=True)
    model_step_s: float = _key(0.001, "integration step of the nonlinear model (force held between commands)",
                               "s", 1e-5, 0.001)
    initial_swing_deg: float = _key(0.0, "payload swing angle at start (θx: in the trolley's direction)", "°",
                                    -45.0, 45.0)
    initial_swing_y_deg: float = _key(0.0, "two axes: payload swing angle θy at start (in the bridge's direction)",
                                      "°", -45.0, 45.0)
    watchdog_periods: float = _key(4.0, "drive watchdog: no valid command for this many periods → zero force and "
                                   "COMMAND_TIMEOUT", "", 1.0, 100.0)
    gateway_heartbeat_timeout_periods: float = _key(
        1.5, "drive watchdog: no gateway heartbeat for this many of its DBC cycle times → zero force and "
        "COMMAND_TIMEOUT", "", 1.0, 100.0)
    lockstep: bool = _key(False, "sim-drive: advance the model one period per received command instead of on its "
                          "own timer (for a gateway with daemon.tick_source lockstep; `cranegw demo` ties its drive "
                          "to daemon.tick_source)")
    lockstep_resend_s: float = _key(2.5, "lockstep: wall time without a command after which the drive sends its "
                                    "period's frames again (a lost command, a gateway not listening yet); must "
                                    "exceed daemon.lockstep_wait_s, so that a frame dropped on purpose stays "
                                    "dropped", "s", 0.01, 600.0)
    lockstep_command_timeout_s: float = _key(3.0, "lockstep: wall time without any command after which an enabled "
                                             "drive trips COMMAND_TIMEOUT, as its watchdog does in real time (the "
                                             "gateway died or hangs; shorter than the unit's RestartSec=5s, so "
                                             "that a restarted gateway finds the trip); must exceed "
                                             "daemon.lockstep_wait_s", "s", 0.01, 600.0)
    gust_time_s: float | None = _key(None, "time of a force impulse on the payload", "s", 0.0, 1e6)
    gust_impulse_n_s: float = _key(0.0, "size of that impulse (horizontal, on the payload, along x)", "N·s",
                                   -1e4, 1e4)
    gust_impulse_y_n_s: float = _key(0.0, "two axes: the impulse's component along y", "N·s", -1e4, 1e4)
    hoist_velocity_loop_per_s: float = _key(50.0, "the hoist drive's velocity loop bandwidth: l̈ = this · "
                                            "(commanded − actual rope speed), within hoist_accel_limit_m_s2", "1/s",
                                            0.1, 1e4)
    hoist_accel_limit_m_s2: float = _key(2.0, "the hoist drive's acceleration limit", "m/s²", 0.01, 100.0)
    sensors: SensorConfig = field(default_factory=SensorConfig)

    def plant(self, crane: CraneConfig) -> CraneConfig:
        """The physical crane: the believed one with this section's overrides."""
        changes = {k: v for k, v in (("rope_length_m", self.rope_length_m),
                                     ("payload_mass_kg", self.payload_mass_kg)) if v is not None}
        return dataclasses.replace(crane, **changes)


HOIST_DRIVES = ("none", "velocity", "position")


@dataclass(frozen=True)
class HoistConfig:
    """The hoist: the drive that holds the payload on its rope and changes the rope length l.

    It runs in velocity or position mode (never in torque mode: the load would fall without a brake);
    `none` is a crane whose rope length stays crane.rope_length_m."""

    drive: str = _key("none", "hoist drive: none = a fixed rope of crane.rope_length_m; velocity = the gateway "
                      "closes the rope-length loop and commands the rope speed; position = the drive closes it and "
                      "gets the planned rope length", choices=HOIST_DRIVES)
    rope_length_min_m: float = _key(0.3, "shortest rope (upper hoist limit): rope targets and readings below are "
                                    "refused", "m", 0.05, 100.0)
    rope_length_max_m: float = _key(1.5, "longest rope (lower hoist limit)", "m", 0.05, 100.0)
    speed_m_s: float = _key(0.2, "rope-speed bound kv of the hoist's S-curve (47)", "m/s", 0.0, 10.0, lo_open=True)
    accel_m_s2: float = _key(0.4, "rope-acceleration bound ka of the hoist's S-curve (47)", "m/s²", 0.0, 10.0,
                             lo_open=True)
    epsilon: float = _key(3.5, "time shift ε of the hoist's S-curve", "", 0.5, 50.0)
    rated_speed_m_s: float = _key(0.2, "rated rope speed: manual mode's full hoist deflection (±1) asks for this "
                                  "(positive: paying out, the rope gets longer)", "m/s", 0.0, 10.0, lo_open=True)
    max_speed_m_s: float = _key(0.5, "physical top rope speed: a hoist-encoder step implying more is implausible",
                                "m/s", 0.0, 100.0, lo_open=True)
    position_gain_per_s: float = _key(10.0, "rope-length loop gain: commanded speed = planned speed + this · "
                                      "(planned − measured length); the gateway's in velocity mode, the drive's "
                                      "in position mode", "1/s", 0.0, 1000.0, lo_open=True)
    following_error_m: float = _key(0.02, "|planned − measured rope length| beyond this → FAULT", "m", 1e-5, 10.0)
    slack_load_fraction: float = _key(0.2, "rope tension reported by the hoist drive below this fraction of the "
                                      "payload's weight m·g → FAULT (slack rope: the load sits on something)", "",
                                      0.0, 1.0)
    rope_filter_s: float = _key(0.05, "time constant with which the planners' rope length follows the hoist "
                                "encoder (the plan plus the filtered measured tracking error)", "s", 0.0, 10.0)


AXES = ("trolley", "bridge")   # x along the bridge, y along the bay: the bridge carries the trolley


@dataclass(frozen=True)
class AxisConfig:
    """One axis of the crane, where it differs from the one-axis keys (crane, controller, limits, sim.sensors).

    `trolley` moves along the bridge (x) and carries the payload; `bridge` moves along the bay (y) and
    carries the trolley: its drive moves bridge + trolley + payload.
    """

    carriage_mass_kg: float | None = _key(None, "mass of this axis's own carriage: the trolley M (default "
                                          "crane.trolley_mass_kg) or the bridge girder (required)", "kg", 0.01, 1e6,
                                          lo_open=True)
    friction_coulomb_n: float | None = _key(None, "fr0 of this axis (default crane.friction_coulomb_n)", "N", 0.0, 1e5)
    friction_xi_m_s: float | None = _key(None, "ξ of this axis (default crane.friction_xi_m_s)", "m/s", 1e-5, 10.0)
    friction_kr_n_s2_m2: float | None = _key(None, "kr of this axis (default crane.friction_kr_n_s2_m2)", "N·s²/m²",
                                             -1e4, 1e4)
    force_limit_n: float | None = _key(None, "force limit of this axis's drive (default controller.force_limit_n)",
                                       "N", 0.0, 1e6, lo_open=True)
    kp_n_m: float | None = _key(None, "kp of this axis (default controller.kp_n_m)", "N/m", 0.0, 1e7)
    kd_n_s_m: float | None = _key(None, "kd of this axis (default controller.kd_n_s_m)", "N·s/m", 0.0, 1e6)
    swing_gain: float | None = _key(None, "λ of this axis's swing-elimination component (default "
                                    "planner.swing_gain)", "m/(s·rad)", 0.0, 1000.0, lo_open=True)
    travel_min_m: float | None = _key(None, "lower soft travel limit (default limits.travel_min_m)", "m", -1e4, 1e4)
    travel_max_m: float | None = _key(None, "upper soft travel limit (default limits.travel_max_m)", "m", -1e4, 1e4)
    max_speed_m_s: float | None = _key(None, "physical top speed (default limits.max_speed_m_s)", "m/s", 0.0, 100.0,
                                       lo_open=True)
    rated_speed_m_s: float | None = _key(None, "rated speed: manual mode's full deflection (default "
                                         "limits.rated_speed_m_s)", "m/s", 0.0, 100.0, lo_open=True)
    encoder_resolution_m: float | None = _key(None, "simulated encoder quantum (default "
                                              "sim.sensors.encoder_resolution_m)", "m", 1e-9, 0.01)
    position_noise_m: float | None = _key(None, "simulated encoder noise (default sim.sensors.position_noise_m)", "m",
                                          0.0, 0.01)


@dataclass(frozen=True)
class BusConfig:
    interface: str = _key("virtual", "python-can interface", choices=tuple(sorted(can.VALID_INTERFACES)))
    channel: str = _key("cranegw", "python-can channel (can0, vcan0, a virtual bus name, ws://127.0.0.1:54701/)")
    bitrate: int = _key(500000, "CAN bit rate (set on the interface by systemd-networkd for socketcan)",
                        "bit/s", 10000, 1000000)


@dataclass(frozen=True)
class FramesConfig:
    """Which DBC message and signal carries each role (swap the DBC and this mapping, never the code)."""

    dbc: str = _key(str(DEFAULT_DBC), "DBC file defining every frame (relative paths: to the config file)")
    roles: dict = _key({}, "role → {message: NAME, signals: {quantity: SIGNAL}}; empty: the built-in mapping")  # noqa: RUF009 (_key returns a field with a default_factory)


TICK_SOURCES = ("timer", "lockstep", "sync")


@dataclass(frozen=True)
class DaemonConfig:
    period_s: float = _key(0.005, "control period", "s", 0.001, 0.020)
    tick_source: str = _key("timer", "what triggers a tick", choices=TICK_SOURCES)
    socket: str = _key("/run/cranegw/cranegw.sock", "control socket path")
    socket_group: str | None = _key(None, "group whose members may use the control socket (besides root)")
    log_dir: str = _key("./cranegw-logs", "MCAP log directory (empty: no MCAP log, for benchmarks only)")
    state_file: str = _key("./cranegw-state/zones.json", "the variable no-go zones' state file (JSON), kept across "
                           "restarts; under systemd in the unit's StateDirectory= (empty: not kept, for tests "
                           "only; docs/CYCLES.md)")
    encoder_timeout_periods: float = _key(3.0, "no valid encoder frame for this many periods → FAULT", "",
                                          1.0, 100.0)
    drive_heartbeat_timeout_periods: float = _key(1.5, "no drive heartbeat for this many of its DBC cycle times "
                                                  "→ FAULT", "", 1.0, 100.0)
    lockstep_wait_s: float = _key(1.0, "lockstep: wall time a tick waits for its period's sensor frames before it "
                                  "ticks without them; under systemd keep it below half of WatchdogSec= (2 s), "
                                  "since the ticks ping the watchdog", "s", 0.001, 60.0)
    e2e_fault_after: int = _key(3, "protected frames of one role not accepted in a row (CRC error, repeated, "
                                "wrong sequence, or a tick without one) → FAULT", "", 1, 15)
    send_fault_after: int = _key(1, "ticks in a row whose command could not be sent → FAULT; 1 (default): the "
                                 "first send failure faults within its tick", "", 1, 100)
    swing_loss_reaction: str = _key(
        "stop", "sun-fang-measured, swing sensor lost while enabled: stop = controlled anti-sway stop on the "
        "model swing, then hold (moves refused until reset); fallback = continue on the model swing, later "
        "moves at most swing_loss_speed_m_s", choices=("stop", "fallback"))
    swing_loss_speed_m_s: float = _key(0.2, "fallback: velocity bound kv of the moves planned after a "
                                       "swing-sensor loss", "m/s", 0.0, 20.0, lo_open=True)
    realtime_priority: int | None = _key(None, "SCHED_FIFO priority when the system permits (None: off)", "",
                                         1, 99)
    lock_memory: bool = _key(False, "mlockall() when the system permits")
    foxglove: str = _key("", "live view: [HOST:]PORT of a Foxglove WebSocket server streaming the log's channels "
                         "(empty: off; HOST defaults to 127.0.0.1)")
    metrics: str = _key("", "plant metrics: [HOST:]PORT of a Prometheus exposition over HTTP (empty: off; HOST "
                        "defaults to 127.0.0.1)")
    scene_interval_s: float = _key(0.1, "the crane in Foxglove's 3D panel: a foxglove.SceneUpdate on /scene (the "
                                   "log and the live view) at most this often, in the daemon's clock (0: off)", "s",
                                   0.0, 60.0)
    opcua: str = _key("", "OPC UA server (OPC 40020, docs/OPCUA.md): [HOST:]PORT of its endpoint (empty: off; HOST "
                      "defaults to 127.0.0.1)")
    opcua_rate_hz: float = _key(10.0, "OPC UA: how often the tick record is copied into the address space", "Hz",
                                0.1, 100.0)
    opcua_users: str = _key("", "OPC UA: users file (`cranegw opcua-passwd`); empty: no users, nobody may call "
                            "methods")
    opcua_security_none: bool = _key(False, "OPC UA: offer the unsecured endpoint (security policy None) beside "
                                     "Basic256Sha256 Sign and SignAndEncrypt")
    opcua_state_dir: str = _key("", "OPC UA: directory of the server's certificate (created on first start) and the "
                                "duty counters (empty: systemd's $STATE_DIRECTORY, else ./cranegw-state)")
    instance: str = _key("", "the crane's name: the instance label of the metrics (empty: the config file's name "
                         "without .yaml, cranegw for the built-in defaults)")


PDO_SETUPS = ("configure", "check")
MOTOR_KINDS = ("linear", "rotary")


# Every CANopen node's own boot keys (each falls back to the network's key of the same name).
def _node_pdo_setup() -> Any:
    return _key(None, "this node's PDO set-up at boot (configure or check; none: canopen.pdo_setup); a mapping its "
                "EDS declares read-only is read and used either way", choices=PDO_SETUPS)


def _node_boot_timeout() -> Any:
    return _key(None, "this node's boot-up wait after NMT reset communication (none: canopen.boot_timeout_s)", "s",
                0.01, 600.0)


def _node_boot_retries() -> Any:
    return _key(None, "NMT reset communication sent again this often when no boot-up comes (none: "
                "canopen.boot_retries)", "", 0, 100)


@dataclass(frozen=True)
class CanopenDriveConfig:
    """A CiA 402 servo drive of an axis in cyclic synchronous torque (CST): RPDO1 controlword + target torque,
    TPDO1 statusword + torque actual, TPDO2 position actual + velocity actual."""

    node_id: int = _key(1, "CANopen node ID", "", 1, 127)
    eds: str = _key(str(EDS_DIR / "cranegw-drive-402.eds"), "EDS file of the drive (relative paths: to the config "
                    "file)")
    motor: str = _key("linear", "linear: 0x6076 is the rated force in mN; rotary: the rated torque in mNm, turned "
                      "into force by radius_m, gear_ratio and efficiency", choices=MOTOR_KINDS)
    radius_m: float = _key(0.05, "rotary: radius of the wheel or drum that moves the axis", "m", 0.0, 10.0,
                           lo_open=True)
    gear_ratio: float = _key(1.0, "rotary: motor turns per wheel turn", "", 0.0, 1e4, lo_open=True)
    efficiency: float = _key(1.0, "rotary: mechanical efficiency η of the gear and wheel (T = F·r / (i·η))", "",
                             0.0, 1.0, lo_open=True)
    increments_per_m: float = _key(100000.0, "position actual 0x6064 increments per m of the axis's travel (and "
                                   "velocity actual 0x606C increments/s per m/s)", "1/m", 0.0, 1e12, lo_open=True)
    max_torque_permille: int | None = _key(None, "max torque 0x6072 written at boot, ‰ of the rated torque (none: "
                                           "the axis's force limit in ‰, rounded up: axes.<axis>.force_limit_n, "
                                           "else controller.force_limit_n)", "‰", 1, 32767)
    quick_stop_option: int = _key(2, "quick stop option code 0x605A written at boot (2: ramp, then Switch on "
                                  "disabled; 6: ramp, then stay in Quick stop active)", "", -32768, 32767)
    abort_connection_option: int = _key(3, "abort connection option code 0x6007 written at boot: the drive's "
                                        "reaction to the gateway's heartbeat lost (0 none, 1 fault, 2 disable "
                                        "voltage, 3 quick stop)", "", 0, 3)
    pdo_setup: str | None = _node_pdo_setup()
    boot_timeout_s: float | None = _node_boot_timeout()
    boot_retries: int | None = _node_boot_retries()
    position_offset_m: float = _key(0.0, "axis position where position actual 0x6064 reads 0 (the drive's homing "
                                    "reference): position = offset + counts / increments_per_m", "m", -1e4, 1e4)
    mode_timeout_s: float = _key(0.5, "the modes of operation display 0x6061 is read again until it shows the mode "
                                 "written to 0x6060, for this long", "s", 0.0, 10.0)
    fault_reset_hold_s: float = _key(0.0, "fault reset: bit 7 of the controlword held high at least this long (drives "
                                     "that need the edge held; 0: until the statusword leaves Fault)", "s", 0.0, 5.0)


@dataclass(frozen=True)
class CanopenEncoderConfig:
    """A CiA 406 encoder on the axis: TPDO1 position value 0x6004."""

    node_id: int | None = _key(2, "CANopen node ID (none: the axis position is the drive's position actual "
                               "0x6064)", "", 1, 127)
    eds: str = _key(str(EDS_DIR / "cranegw-encoder-406.eds"), "EDS file of the encoder (relative paths: to the "
                    "config file)")
    increments_per_m: float = _key(100000.0, "position value 0x6004 increments per m of the axis's travel", "1/m",
                                   0.0, 1e12, lo_open=True)
    pdo_setup: str | None = _node_pdo_setup()
    boot_timeout_s: float | None = _node_boot_timeout()
    boot_retries: int | None = _node_boot_retries()
    position_offset_m: float = _key(0.0, "axis position where the position value 0x6004 reads 0 (as a CiA 406 preset "
                                    "would set it): position = offset + counts / increments_per_m; 0x6004 is read at "
                                    "its EDS width and unwrapped across 0", "m", -1e4, 1e4)


@dataclass(frozen=True)
class CanopenBridgeDriveConfig(CanopenDriveConfig):
    """The bridge's CiA 402 drive on a two-axis crane (`axes.bridge`), as the trolley's."""

    node_id: int = _key(4, "CANopen node ID (used on a two-axis crane, `axes.bridge`)", "", 1, 127)


@dataclass(frozen=True)
class CanopenBridgeEncoderConfig(CanopenEncoderConfig):
    """The bridge's CiA 406 encoder on a two-axis crane (`axes.bridge`), as the trolley's."""

    node_id: int | None = _key(5, "CANopen node ID (used on a two-axis crane, `axes.bridge`; none: the bridge "
                               "position is the bridge drive's position actual 0x6064)", "", 1, 127)


@dataclass(frozen=True)
class CanopenHoistDriveConfig(CanopenDriveConfig):
    """The hoist's CiA 402 drive (a crane with a hoist, `hoist.drive` velocity or position), as an axis's but in
    cyclic synchronous velocity (CSV, RPDO1 controlword + target velocity 0x60FF) or position (CSP, target
    position 0x607A), never torque: its position actual 0x6064 is the rope length, its torque actual 0x6077 the
    rope tension."""

    node_id: int = _key(6, "CANopen node ID (used on a crane with a hoist, `hoist.drive` velocity or position)", "",
                        1, 127)
    eds: str = _key(str(EDS_DIR / "cranegw-hoist-402.eds"), "EDS file of the hoist drive (relative paths: to the "
                    "config file)")
    motor: str = _key("linear", "linear: 0x6076 is the rated force on the rope in mN; rotary: the rated torque in "
                      "mNm, turned into rope force by radius_m (the drum), gear_ratio and efficiency",
                      choices=MOTOR_KINDS)
    increments_per_m: float = _key(100000.0, "position actual 0x6064 increments per m of rope (and 0x607A, "
                                   "0x60FF, 0x606C: increments, increments/s per m, m/s)", "1/m", 0.0, 1e12,
                                   lo_open=True)
    max_torque_permille: int | None = _key(None, "max torque 0x6072 written at boot, ‰ of the rated torque (none: "
                                           "not written, the drive's own)", "‰", 1, 32767)


@dataclass(frozen=True)
class CanopenInclinometerConfig:
    """A CiA 410 swing sensor (a rope-angle sensor at the trolley): TPDO1 slope long16 0x6010 (θ, along the
    trolley's travel x), and on a two-axis crane slope lateral16 0x6020 beside it (θy, along the bridge's y)."""

    node_id: int | None = _key(3, "CANopen node ID (none: no swing sensor)", "", 1, 127)
    eds: str = _key(str(EDS_DIR / "cranegw-inclinometer-410.eds"), "EDS file of the swing sensor (relative "
                    "paths: to the config file)")
    resolution_mdeg: int = _key(10, "resolution 0x6000 written at boot, in 0.001° (10: the slope 0x6010 counts "
                                "0.01°, and so does 0x6020)", "m°", 1, 1000)
    pdo_setup: str | None = _node_pdo_setup()
    boot_timeout_s: float | None = _node_boot_timeout()
    boot_retries: int | None = _node_boot_retries()


@dataclass(frozen=True)
class CanopenLeverConfig:
    """One lever of the CiA 401 master switch: an analog input 0x6401 (integer16) read as a deflection."""

    subindex: int = _key(1, "its analog input's subindex of 0x6401 (read analog input 16-bit)", "", 1, 254)
    full_scale_counts: int = _key(32767, "the analog input's counts at full deflection: counts / this is the "
                                  "deflection −1 … 1 (beyond it reads ±1, the lever's end stop)", "", 1, 32767)
    deadband: float = _key(0.02, "deflections smaller than this read 0, larger ones are rescaled so that full "
                           "deflection stays 1 (a lever at rest reads a few counts off zero)", "", 0.0, 0.5)


@dataclass(frozen=True)
class CanopenBridgeLeverConfig(CanopenLeverConfig):
    subindex: int = _key(2, "its analog input's subindex of 0x6401 (used on a two-axis crane)", "", 1, 254)


@dataclass(frozen=True)
class CanopenHoistLeverConfig(CanopenLeverConfig):
    subindex: int = _key(3, "its analog input's subindex of 0x6401 (used on a crane with a hoist; positive pays "
                         "out)", "", 1, 254)


@dataclass(frozen=True)
class CanopenMasterSwitchConfig:
    """The operator's master switch as a CiA 401 generic I/O node (manual.master_switch): one TPDO, synchronous,
    with a 0x6401 analog input per lever and the 0x6000 digital inputs that carry the enable (deadman) bit."""

    node_id: int = _key(10, "CANopen node ID (used with manual.master_switch)", "", 1, 127)
    eds: str = _key(str(EDS_DIR / "cranegw-master-switch-401.eds"), "EDS file of the master switch (relative "
                    "paths: to the config file)")
    tpdo: int = _key(1, "the TPDO that carries the levers and the enable bit; its COB-ID is the CiA 301 default of "
                     "that TPDO (0x180, 0x280, 0x380, 0x480 + node ID)", "", 1, 4)
    enable_subindex: int = _key(1, "the subindex of 0x6000 (read digital input 8-bit) holding the enable bit", "",
                                1, 254)
    enable_bit: int = _key(0, "the enable (deadman) bit in that byte of digital inputs", "", 0, 7)
    trolley: CanopenLeverConfig = field(default_factory=CanopenLeverConfig)
    bridge: CanopenBridgeLeverConfig = field(default_factory=CanopenBridgeLeverConfig)
    hoist: CanopenHoistLeverConfig = field(default_factory=CanopenHoistLeverConfig)
    pdo_setup: str | None = _node_pdo_setup()
    boot_timeout_s: float | None = _node_boot_timeout()
    boot_retries: int | None = _node_boot_retries()


@dataclass(frozen=True)
class CanopenConfig:
    """The CANopen network: the gateway is its NMT master, SYNC producer and heartbeat consumer."""

    master_node_id: int = _key(127, "the gateway's own node ID: its heartbeat is 0x700 + this, and the drive's "
                               "heartbeat consumer 0x1016 watches it", "", 1, 127)
    heartbeat_ms: int = _key(50, "heartbeat producer time 0x1017 written to every node, and the gateway's own; "
                             "a heartbeat missing for 1.5 of these faults", "ms", 10, 10000)
    pdo_setup: str = _key("configure", "at boot: configure = write the PDO maps and communication parameters, then "
                          "read them back; check = only read and compare (a drive configured by its own tool)",
                          choices=PDO_SETUPS)
    sdo_timeout_s: float = _key(0.1, "an SDO answer later than this at boot faults", "s", 0.001, 10.0)
    boot_timeout_s: float = _key(10.0, "boot-up after NMT reset communication later than this: NMT reset communication "
                                 "again (boot_retries), then the node waits for its boot-up, not booted (no fault); "
                                 "the first PDOs after NMT start later than this fault", "s", 0.01, 600.0)
    boot_retries: int = _key(2, "NMT reset communication sent again this often to a node whose boot-up does not come",
                             "", 0, 100)
    state_timeout_s: float = _key(0.5, "a CiA 402 step (shutdown, switch on, enable operation, fault reset) not "
                                  "confirmed by the statusword within this faults", "s", 0.001, 10.0)
    tpdo_missing_fault_after: int = _key(1, "SYNCs in a row after which a TPDO did not arrive before the next tick "
                                         "→ FAULT", "", 1, 100)
    trolley_drive: CanopenDriveConfig = field(default_factory=CanopenDriveConfig)
    trolley_encoder: CanopenEncoderConfig = field(default_factory=CanopenEncoderConfig)
    bridge_drive: CanopenBridgeDriveConfig = field(default_factory=CanopenBridgeDriveConfig)
    bridge_encoder: CanopenBridgeEncoderConfig = field(default_factory=CanopenBridgeEncoderConfig)
    hoist_drive: CanopenHoistDriveConfig = field(default_factory=CanopenHoistDriveConfig)
    swing_sensor: CanopenInclinometerConfig = field(default_factory=CanopenInclinometerConfig)
    master_switch: CanopenMasterSwitchConfig = field(default_factory=CanopenMasterSwitchConfig)


PROTOCOLS = ("dbc", "canopen")


@dataclass(frozen=True)
class ZoneConfig:
    """A no-go zone: a box from the floor up to `top_m` in the crane's coordinates, which the load keeps
    `margin_m` away from (docs/ZONES.md). Every key but `y_m` is required."""

    name: str = _key("", "the zone's name (unique; refusals name it)")
    x_m: tuple | None = _key(None, "[min, max] of the box along the trolley axis x", "m", -1e4, 1e4)
    y_m: tuple | None = _key(None, "[min, max] along the bridge axis y (two-axis crane only; omitted: every y)", "m",
                             -1e4, 1e4)
    top_m: float | None = _key(None, "the box's top above the floor (at most crane.suspension_height_m)", "m", 0.0,
                               1000.0)
    margin_m: float | None = _key(None, "the clearance the load keeps from the box (covers the load's own size)", "m",
                                  0.0, 100.0)


@dataclass(frozen=True)
class Config:
    protocol: str = _key("dbc", "drive protocol on the bus: dbc = the frames of `frames.dbc` with E2E protection; "
                         "canopen = CiA 402 drives (CST; the hoist's CSV or CSP), CiA 406 encoders, CiA 410 swing "
                         "sensor (`canopen.*`)",
                         choices=PROTOCOLS)
    crane: CraneConfig = field(default_factory=CraneConfig)
    axes: dict = _key({}, "axis name → what differs for that axis (AxisConfig); empty: one axis, the trolley; with "  # noqa: RUF009 (_key returns a field with a default_factory)
                      "bridge: two axes", choices=AXES, entries=AxisConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    hoist: HoistConfig = field(default_factory=HoistConfig)
    manual: ManualConfig = field(default_factory=ManualConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    bus: BusConfig = field(default_factory=BusConfig)
    frames: FramesConfig = field(default_factory=FramesConfig)
    canopen: CanopenConfig = field(default_factory=CanopenConfig)
    daemon: DaemonConfig = field(default_factory=DaemonConfig)
    zones: tuple = _key((), "the fixed no-go zones: a list of boxes (ZoneConfig) the load never enters "
                        "(docs/ZONES.md)", items=ZoneConfig)
    source: str = field(default="<built-in defaults>", compare=False, metadata={"internal": True})


