"""Per-frame cost of the frame codec: encode and decode median and p99 per role, in µs.

    .venv/bin/python -m bench.codec [--frames N]      (from the repository root)

Each call is timed on its own with perf_counter_ns (the timer adds ~0.1 µs), after a warm-up, with the
garbage collector frozen as in the daemon. The bare cantools calls underneath are timed too, to show what
the mapping, range checks and CRC add; and one frame sent and received on a python-can `virtual` bus, as
the lockstep demo moves every frame, as the `OwnFrame` the gateway sends and as a plain `can.Message`.
"""

from __future__ import annotations

import argparse
import gc
import statistics
import sys
import time
from collections.abc import Callable

import can
import cantools

from cranegw.io.bus import OwnFrame
from cranegw.protocol.dbc.codec import FrameCodec

SAMPLES = {
    "command": {"force_n": -12.345, "enable": True, "quick_stop": False},
    "encoder": {"trolley_position_m": 0.61234},
    "swing": {"swing_angle_rad": -0.0321, "swing_rate_rad_s": 0.123},
    "status": {"drive_state": 1, "fault_code": 0, "actual_force_n": -12.345},
}


def _time_us(fn: Callable[[], object], n: int) -> tuple[float, float]:
    for _ in range(min(n, 2000)):
        fn()
    samples = []
    clock = time.perf_counter_ns
    for _ in range(n):
        t0 = clock()
        fn()
        samples.append(clock() - t0)
    samples.sort()
    return statistics.median(samples) / 1e3, samples[int(0.99 * (n - 1))] / 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=50000, help="timed calls per measurement")
    n = parser.parse_args().frames
    codec = FrameCodec()
    database = cantools.database.load_file(codec.dbc_path)
    gc.collect()
    gc.freeze()
    print(f"command: {sys.executable} -m bench.codec {' '.join(sys.argv[1:])}   ({n} calls each, Python "
          f"{sys.version.split()[0]})")
    print(f"{'role':<10} {'encode med':>11} {'p99':>7} {'decode med':>11} {'p99':>7}   "
          f"{'cantools enc':>12} {'dec':>6}  (µs)")
    for role, values in SAMPLES.items():
        arb_id, data = codec.encode(role, values, 7)
        enc = _time_us(lambda role=role, values=values: codec.encode(role, values, 7), n)
        dec = _time_us(lambda arb_id=arb_id, data=data: codec.decode(arb_id, data), n)
        message = database.get_message_by_name(codec.message_name(role))
        raw = message.decode(data, decode_choices=False)
        bare_enc = _time_us(lambda m=message, raw=raw: m.encode(raw, padding=False, strict=False), n)
        bare_dec = _time_us(lambda m=message, data=data: m.decode(data, decode_choices=False), n)
        print(f"{role:<10} {enc[0]:>11.2f} {enc[1]:>7.2f} {dec[0]:>11.2f} {dec[1]:>7.2f}   "
              f"{bare_enc[0]:>12.2f} {bare_dec[0]:>6.2f}")
    encoder_frame = codec.encode("encoder", SAMPLES["encoder"], 3)
    swing_frame = codec.encode("swing", SAMPLES["swing"], 3)
    tick = _time_us(lambda: (codec.decode(*encoder_frame), codec.decode(*swing_frame),
                             codec.encode("command", SAMPLES["command"], 3),
                             codec.encode("gateway_heartbeat", {"gateway_state": 1}, 3)), n)
    print(f"a gateway tick's frame work (decode encoder + swing, encode command + heartbeat): "
          f"median {tick[0]:.1f} µs, p99 {tick[1]:.1f} µs")
    with can.Bus(interface="virtual", channel="bench-codec", receive_own_messages=False) as tx, \
            can.Bus(interface="virtual", channel="bench-codec") as rx:
        for kind in (OwnFrame, can.Message):
            hop = _time_us(lambda kind=kind: (tx.send(kind(arbitration_id=0x10, data=b"\x01" * 6,
                                                           is_extended_id=False), timeout=0.0), rx.recv(0.0)), n)
            print(f"one frame sent and received on a virtual bus as {kind.__name__}: median {hop[0]:.1f} µs, "
                  f"p99 {hop[1]:.1f} µs")


if __name__ == "__main__":
    main()
