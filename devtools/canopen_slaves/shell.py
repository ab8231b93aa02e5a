"""The slaves on a python-can bus: each frame to the nodes as it comes, every SYNC one period of the crane
(lockstep on SYNC, as `sim-drive --lockstep`), what they send out at once."""

from __future__ import annotations

from collections.abc import Callable

import can

from devtools.canopen_slaves.crane import SlaveCrane


def serve(crane: SlaveCrane, bus: can.BusABC, period_s: float, stopping: Callable[[], bool]) -> None:
    def send(frames: list[tuple[int, bytes]]) -> None:
        for arbitration_id, data in frames:
            bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))

    send(crane.output_frames(crane.t))                             # powered on: the boot-ups
    while not stopping():
        msg = bus.recv(timeout=0.2)
        if msg is None or msg.is_error_frame or msg.is_extended_id:
            continue
        if crane.on_frame(crane.t, msg.arbitration_id, bytes(msg.data)):
            crane.advance(period_s)
        send(crane.output_frames(crane.t))
