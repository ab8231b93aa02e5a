"""A python canopen `Network` without a bus of its own, for simulated nodes that run in lockstep or in an
asyncio shell.

Frames the nodes send queue in `outbox` (the shell sends them through the fault injector); frames received
are fed in with `notify` (canopen's own entry point for a custom interface); periodic sends (the NMT
slave's heartbeat) are `TickedTask`s that `tick(t)` fires on the node's clock, so that a heartbeat keeps
its period in crane time in lockstep, and can change its data over any bus (python-can-remote's periodic
tasks cannot).
"""

from __future__ import annotations

import canopen


class TickedTask:
    """A periodic frame fired by `FrameNetwork.tick`: the first at once, then phase-locked to it."""

    def __init__(self, network: FrameNetwork, can_id: int, data: bytes, period: float):
        self.network = network
        self.can_id = can_id
        self.data = bytes(data)
        self.period = period
        self.next_at: float | None = None

    def fire(self, t: float) -> None:
        if self.next_at is None or t >= self.next_at - 1e-9:
            # rounding each send to the next tick must not add up
            self.next_at = t + self.period if self.next_at is None else max(self.next_at + self.period, t)
            self.network.outbox.append((self.can_id, self.data))

    def update(self, data: bytes) -> None:
        self.data = bytes(data)

    def stop(self) -> None:
        if self in self.network.tasks:
            self.network.tasks.remove(self)


class FrameNetwork(canopen.Network):
    def __init__(self) -> None:
        super().__init__(None)
        self.outbox: list[tuple[int, bytes]] = []
        self.tasks: list[TickedTask] = []

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        self.outbox.append((can_id, bytes(data)))

    def send_periodic(self, can_id: int, data: bytes, period: float, remote: bool = False) -> TickedTask:
        task = TickedTask(self, can_id, data, period)
        self.tasks.append(task)
        return task

    def tick(self, t: float) -> None:
        for task in list(self.tasks):
            task.fire(t)

    def take(self) -> list[tuple[int, bytes]]:
        out, self.outbox = self.outbox, []
        return out
