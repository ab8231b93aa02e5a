"""`sim-drive`: the simulated drive node on any python-can bus."""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys
from collections.abc import Sequence

from cranegw.config import PROTOCOLS, ConfigError, load_config, with_overrides
from cranegw.config.plant import plant_config
from cranegw.config.profile import load_profile
from cranegw.core.physics import ModelDiverged, model_range_problems
from cranegw.io.bus import BusError, open_bus, parse_bus_spec
from cranegw.io.logfmt import setup_logging
from cranegw.protocol.base import CommandError
from sim_drive.faults import KINDS, parse_fault
from sim_drive.shell import DriveShell

log = logging.getLogger("sim-drive")


async def _serve(shell: DriveShell) -> None:
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, shell.stop)
    await shell.run()


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sim-drive", description="Simulated crane drive on a CAN bus")
    parser.add_argument("--config", help="YAML config (default: built-in, the paper's crane)")
    parser.add_argument("--bus", metavar="INTERFACE:CHANNEL", help="override bus.* (e.g. socketcan:vcan0)")
    parser.add_argument("--protocol", choices=PROTOCOLS, help="override protocol: the DBC drive or the CANopen nodes")
    parser.add_argument("--lockstep", action="store_true",
                        help="override sim.lockstep: advance one period per received command (for a gateway with "
                             "daemon.tick_source lockstep)")
    parser.add_argument("--plant", metavar="CONFIG",
                        help="the simulated crane's true parameters (masses, friction, rope, sensors: "
                             "cranegw.config.plant.PLANT_KEYS) from this config; the rest stays --config's, the "
                             "gateway's")
    parser.add_argument("--fault", action="append", default=[], metavar="KIND[:key=value,…]",
                        help=f"inject a fault (repeatable; kinds: {', '.join(KINDS)}; keys: role, count, bits, at, "
                             "duration, delay; see sim_drive/faults.py), e.g. stop:role=encoder,at=2,duration=0.02")
    parser.add_argument("--fault-seed", type=int, default=1, help="seed of the fault generator (bit flips, flood)")
    parser.add_argument("--control", metavar="PATH",
                        help="Unix socket for runtime fault control, JSON lines (see sim_drive/shell.py)")
    parser.add_argument("--master-switch", metavar="PROFILE.yaml",
                        help="also be the operator's master switch, playing this profile's deflections and enable "
                             "bit over time (dbc: the MasterSwitch frame; canopen: a CiA 401 node, "
                             "canopen.master_switch; config/manual-release.yaml is a sample)")
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)
    setup_logging(args.verbose)
    try:
        faults = [parse_fault(spec) for spec in args.fault]
        cfg = load_config(args.config)
        if args.protocol:
            cfg = with_overrides(cfg, protocol=args.protocol)
        if args.bus:
            interface, channel = parse_bus_spec(args.bus)
            cfg = with_overrides(cfg, bus={"interface": interface, "channel": channel})
        if args.lockstep:
            cfg = with_overrides(cfg, sim={"lockstep": True})
        if args.plant:
            cfg = plant_config(cfg, load_config(args.plant))
        profile = load_profile(args.master_switch) if args.master_switch else None
        shell = DriveShell(cfg, None, lockstep=cfg.sim.lockstep, faults=faults, fault_seed=args.fault_seed,
                           control=args.control, master_switch=profile)
        shell.bus = open_bus(cfg.bus)
    except (ConfigError, ValueError, BusError) as exc:
        print(f"sim-drive: {exc}", file=sys.stderr)
        return 2
    log.info("simulated %s drive on %s:%s (%s), the crane of %s", cfg.protocol, cfg.bus.interface, cfg.bus.channel,
             "lockstep" if cfg.sim.lockstep else "real time", cfg.source)
    try:
        asyncio.run(_serve(shell))
    except (ModelDiverged, CommandError) as exc:
        # a reading beyond its frame's range, on the way to diverging: the model's range is the likely cause
        cause = "" if isinstance(exc, ModelDiverged) else "".join(f"; {p}" for p in model_range_problems(cfg))
        print(f"sim-drive: {exc}{cause}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
