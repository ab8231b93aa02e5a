"""The slave set on the paper's crane, as a test rig drives it: a drive, an encoder and a swing sensor at node
IDs 10, 11 and 12 around one `CraneModel`, with a config for the gateway written for them (their EDS files,
a rotary motor scaled by gear and wheel), and `VARIANTS`: one per way a device differs from the plain
profile.

`SlaveCrane` has the drive-side interface of `devtools.harness.CanopenRig` (frames out by time, frames in,
SYNC steps the process, the physics advance one period), so `SlaveRig` is that rig on these slaves.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from cranegw.config import Config, with_overrides
from cranegw.core.physics import CraneModel
from devtools.canopen_slaves.devices import Drive402, DriveQuirks, Encoder406, Inclinometer410, InclinometerQuirks
from devtools.canopen_slaves.node import OPERATIONAL, Quirks, Slave
from devtools.harness import CanopenRecordingRig
from sim_drive.faults import FrameTargets

DRIVE, ENCODER, SENSOR, MASTER = 10, 11, 12, 127


@dataclass
class Variant:
    """The slaves' quirks, where the trolley starts, and what the integrator writes in the config for them."""

    drive: DriveQuirks = field(default_factory=DriveQuirks)
    encoder: Quirks = field(default_factory=Quirks)
    sensor: InclinometerQuirks = field(default_factory=InclinometerQuirks)
    encoder_signed: bool = False
    encoder_zero_at_m: float = 0.0
    start_m: float = 0.0
    config: dict[str, Any] = field(default_factory=dict)      # canopen.* keys


VARIANTS: dict[str, Variant] = {
    "plain": Variant(),
    # finding 1: TPDO COB-IDs with bit 30 (RTR not allowed) held at 1, or a write with it 0 refused
    "rtr_held": Variant(drive=DriveQuirks(rtr="held"), encoder=Quirks(rtr="held")),
    "rtr_refused": Variant(encoder=Quirks(rtr="refused"), sensor=InclinometerQuirks(rtr="refused")),
    # finding 2: an inclinometer with a fixed two-axis map, and pdo_setup per node
    "fixed_map": Variant(sensor=InclinometerQuirks(fixed_map=True)),
    "fixed_map_checked": Variant(sensor=InclinometerQuirks(fixed_map=True, synchronous=True),
                                 config={"pdo_setup": "check", "trolley_drive.pdo_setup": "configure",
                                         "trolley_encoder.pdo_setup": "configure"}),
    # finding 3: every expedited upload answered with 4 bytes
    "sdo_padded": Variant(drive=DriveQuirks(sdo_pad=True), encoder=Quirks(sdo_pad=True),
                          sensor=InclinometerQuirks(sdo_pad=True)),
    # finding 4: a U32 encoder a few µm short of its zero; a signed one; an encoder zeroed elsewhere
    "below_zero": Variant(start_m=-8e-6),
    "signed_encoder": Variant(encoder_signed=True, start_m=-8e-6),
    "offset_encoder": Variant(encoder_zero_at_m=-0.25, config={"trolley_encoder.position_offset_m": -0.25}),
    # finding 5: a drive whose boot-up takes 3 s (longer than the old 2 s default)
    "slow_boot": Variant(drive=DriveQuirks(boot_delay_s=3.0)),
    # finding 6: a drive that takes 50 ms to switch modes
    "slow_mode": Variant(drive=DriveQuirks(mode_delay_s=0.05)),
    # finding 8: a drive in local control until switched to remote; a drive that needs bit 7 held for 30 ms
    # to reset a fault
    "local_control": Variant(drive=DriveQuirks(local=True)),
    # several at once, as a set bought from three vendors would be (the vcan test's set)
    "market": Variant(drive=DriveQuirks(rtr="held", sdo_pad=True, mode_delay_s=0.05, reset_hold_s=0.03),
                      encoder=Quirks(rtr="refused"), sensor=InclinometerQuirks(fixed_map=True, sdo_pad=True),
                      start_m=-8e-6, config={"trolley_drive.fault_reset_hold_s": 0.04}),
    "reset_held": Variant(drive=DriveQuirks(reset_hold_s=0.03), config={"trolley_drive.fault_reset_hold_s": 0.04}),
}


class SlaveCrane:
    """The three slaves and the crane under them."""

    def __init__(self, cfg: Config, variant: Variant):
        self.period = cfg.daemon.period_s
        self.model = CraneModel(cfg.sim.plant(cfg.crane))
        self.model.trolley_position = variant.start_m
        # each crane its own copy of the quirks: a test switches some of them (local control) on its devices
        self.drive = Drive402(DRIVE, replace(variant.drive))
        self.encoder = Encoder406(ENCODER, replace(variant.encoder), variant.encoder_signed, variant.encoder_zero_at_m)
        self.sensor = Inclinometer410(SENSOR, replace(variant.sensor))
        self.nodes: list[Slave] = [self.drive, self.encoder, self.sensor]
        self.t = 0.0
        self.force = 0.0
        self.gateway_heartbeat_id = 0x700 + MASTER
        self.command_ids = frozenset({0x200 + DRIVE})

    def fault_targets(self) -> FrameTargets:
        roles = {"status": 0x180 + DRIVE, "drive_position": 0x280 + DRIVE, "encoder": 0x180 + ENCODER,
                 "swing": 0x180 + SENSOR, "drive_heartbeat": 0x700 + DRIVE, "encoder_heartbeat": 0x700 + ENCODER,
                 "swing_heartbeat": 0x700 + SENSOR}
        return FrameTargets(roles, frozenset(roles.values()), lambda counter: (0x200 + DRIVE, bytes(4)))

    def output_frames(self, t: float) -> list[tuple[int, bytes]]:
        return [frame for node in self.nodes for frame in node.take_frames(t)]

    def on_frame(self, t: float, arbitration_id: int, data: bytes) -> bool:
        stepped = False
        if arbitration_id == 0x080:
            x, v, theta, _ = self.model.axis_states()[0]
            self.drive.sample(x, v)
            self.encoder.sample(x)
            self.sensor.sample(theta, 0.0)
        for node in self.nodes:
            stepped |= node.on_frame(t, arbitration_id, data)
        return stepped

    def apply(self, fault: Any) -> None:
        raise ValueError(f"the independent slaves take no node fault ({fault.kind}): call their devices directly")

    def watchdog(self, t: float) -> None:
        """No RPDO watchdog on these devices (the heartbeat consumer is their supervision)."""

    def advance(self, period: float) -> None:
        self.force = self.drive.force() if self.drive.state == OPERATIONAL else 0.0
        self.model.advance(self.force, period)
        self.t += period


def write_eds(directory: Path, crane: SlaveCrane) -> dict[str, Path]:
    """The three EDS files, as their vendors would ship them."""
    directory.mkdir(parents=True, exist_ok=True)
    out = {}
    for section, node in (("trolley_drive", crane.drive), ("trolley_encoder", crane.encoder),
                          ("swing_sensor", crane.sensor)):
        path = directory / f"{node.product}-{node.node_id}.eds"
        path.write_text(node.eds())
        out[section] = path
    return out


def slave_keys(directory: Path, variant: Variant, base: Config | None = None) -> dict[str, Any]:
    """The `canopen.*` keys an integrator writes for these slaves, from their EDS files (written to `directory`)
    and their manuals."""
    crane = SlaveCrane(base or Config(), variant)
    eds = write_eds(directory, crane)
    drive = crane.drive
    return {"trolley_drive.node_id": DRIVE, "trolley_drive.eds": str(eds["trolley_drive"]),
            "trolley_drive.motor": "rotary", "trolley_drive.radius_m": drive.radius_m,
            "trolley_drive.gear_ratio": drive.gear_ratio, "trolley_drive.efficiency": drive.efficiency,
            "trolley_drive.increments_per_m": drive.increments_per_m,
            "trolley_encoder.node_id": ENCODER, "trolley_encoder.eds": str(eds["trolley_encoder"]),
            "trolley_encoder.increments_per_m": crane.encoder.increments_per_m,
            "swing_sensor.node_id": SENSOR, "swing_sensor.eds": str(eds["swing_sensor"]),
            "master_node_id": MASTER, **variant.config}


def slave_config(directory: Path, variant: Variant, base: Config | None = None) -> Config:
    """The gateway's config for these slaves."""
    return with_overrides(base or Config(), protocol="canopen", canopen=slave_keys(directory, variant, base))


def nested(keys: dict[str, Any]) -> dict[str, Any]:
    """Dotted keys (`trolley_drive.node_id`) as the nested sections of a YAML config."""
    out: dict[str, Any] = {}
    for key, value in keys.items():
        *sections, name = key.split(".")
        node = out
        for section in sections:
            node = node.setdefault(section, {})
        node[name] = value
    return out


class SlaveRig(CanopenRecordingRig):
    """`CanopenRecordingRig` on the independent slaves instead of the project's simulated nodes."""

    def __init__(self, directory: Path, variant: Variant | str = "plain", base: Config | None = None,
                 prepare: Callable[[SlaveCrane], None] | None = None):
        self.variant = VARIANTS[variant] if isinstance(variant, str) else variant
        self.prepare = prepare
        super().__init__(slave_config(directory, self.variant, base))
        self.applied_n: list[float] = []           # the force the drive put on the trolley, per period

    def _period(self) -> None:
        super()._period()
        self.applied_n.append(self.drive.force)

    def simulated(self) -> SlaveCrane:
        crane = SlaveCrane(self.cfg, self.variant)
        if self.prepare is not None:
            self.prepare(crane)
        return crane
