"""Run the independent slaves on a bus, in lockstep with the gateway's SYNC (as `sim-drive --lockstep`):

    python -m devtools.canopen_slaves --bus socketcan:vcan0 --variant rtr_held --write-config DIR

writes their EDS files and the gateway's config for them (`DIR/crane.yaml`, for `cranegw run --config`),
then answers on the bus until SIGTERM. Each SYNC advances the crane one period; the nodes' clocks (heartbeats,
boot-up delays, event timers) are the SYNCs counted.
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

import can
import yaml

from cranegw.config import Config, load_config
from devtools.canopen_slaves.crane import VARIANTS, SlaveCrane, nested, slave_keys
from devtools.canopen_slaves.shell import serve


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m devtools.canopen_slaves", description=__doc__.splitlines()[0])
    parser.add_argument("--bus", required=True, help="INTERFACE:CHANNEL, e.g. socketcan:vcan0")
    parser.add_argument("--variant", default="plain", choices=sorted(VARIANTS))
    parser.add_argument("--write-config", type=Path, required=True, metavar="DIR",
                        help="where the EDS files and crane.yaml go")
    parser.add_argument("--config", type=Path, help="a config whose keys crane.yaml starts from (daemon, bus …)")
    args = parser.parse_args(argv)
    interface, _, channel = args.bus.partition(":")
    base_text = args.config.read_text() if args.config else ""
    base = load_config(args.config) if args.config else Config()
    variant = VARIANTS[args.variant]
    mapping = yaml.safe_load(base_text) or {}
    mapping["protocol"] = "canopen"
    mapping.setdefault("canopen", {}).update(nested(slave_keys(args.write_config, variant, base)))
    (args.write_config / "crane.yaml").write_text(yaml.safe_dump(mapping, sort_keys=False))
    cfg = load_config(args.write_config / "crane.yaml")
    crane = SlaveCrane(cfg, variant)
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(True))
    with can.Bus(interface=interface, channel=channel, receive_own_messages=False) as bus:
        print(f"canopen_slaves: {args.variant} on {args.bus}, nodes 10 11 12", file=sys.stderr, flush=True)
        serve(crane, bus, cfg.daemon.period_s, lambda: bool(stopping))
    return 0


if __name__ == "__main__":
    sys.exit(main())
