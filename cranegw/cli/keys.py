"""`cranegw jog --keys`: the keyboard as a master switch, in an interactive terminal.

Arrow keys drive (→ ← the trolley along ±x, ↑ ↓ the bridge along ±y on a two-axis crane) at the deflection
`--speed` for as long as the key is held; space stops at once; q (or Ctrl-C) releases and quits. A terminal
reports presses, not releases: a held key repeats, so a key counts as released when no repeat came for
`RELEASE_S`, which is longer than the usual auto-repeat delay (250–660 ms). `KeyJog` is that state, fed the
bytes read and the time (s); the terminal shell is `run_keys`.
"""

from __future__ import annotations

import contextlib
import os
import select
import sys
import termios
import time
import tty
from collections.abc import Callable, Iterator, Sequence
from typing import Any

RELEASE_S = 0.7
ARROWS = {b"\x1b[C": ("trolley", 1.0), b"\x1b[D": ("trolley", -1.0), b"\x1b[A": ("bridge", 1.0),
          b"\x1b[B": ("bridge", -1.0)}
PAGE = (b"\x1b[5~", b"\x1b[6~")      # page up, page down: the hoist's keys
STOP, QUIT = b" ", (b"q", b"Q", b"\x03")


def split_keys(data: bytes) -> list[bytes]:
    """The keys in the bytes read from a terminal: escape sequences (arrows, page up/down) and single bytes."""
    keys, i = [], 0
    while i < len(data):
        if data[i:i + 2] == b"\x1b[":
            end = i + 2
            while end < len(data) and not 0x40 <= data[end] <= 0x7E:
                end += 1
            keys.append(data[i:end + 1])
            i = end + 1
        else:
            keys.append(data[i:i + 1])
            i += 1
    return keys


class KeyJog:
    """Which axis is driven by the key held, at `speed` (a deflection 0 … 1), for the axes `axes`."""

    def __init__(self, axes: Sequence[str], speed: float, release_s: float = RELEASE_S):
        self.axes = tuple(axes)
        self.speed = speed
        self.release_s = release_s
        self._held: dict[str, tuple[float, float]] = {}     # axis → (direction, last press s)
        self.quit = False
        self.note = ""

    def press(self, key: bytes, now: float) -> None:
        if key in QUIT:
            self.quit = True
            self._held.clear()
        elif key == STOP:
            self._held.clear()
            self.note = "stop"
        elif key in PAGE:
            self.note = "the hoist is not driven in manual mode"
        elif key in ARROWS:
            axis, direction = ARROWS[key]
            if axis not in self.axes:
                self.note = f"this crane has no {axis}"
                return
            self._held[axis] = (direction, now)
            self.note = ""

    def deflections(self, now: float) -> tuple[float, ...]:
        for axis, (_, at) in list(self._held.items()):
            if now - at > self.release_s:
                del self._held[axis]
        return tuple(self._held[axis][0] * self.speed if axis in self._held else 0.0 for axis in self.axes)


@contextlib.contextmanager
def _cbreak(fd: int) -> Iterator[None]:
    saved = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        yield
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def run_keys(axes: Sequence[str], speed: float, refresh_s: Callable[[], float],
             send: Callable[[tuple[float, ...]], Any], out: Any = sys.stdout) -> None:
    """The terminal loop: read keys, send the deflections every `refresh_s()` seconds (and at once on a change)
    until q."""
    fd = sys.stdin.fileno()
    if not os.isatty(fd):
        raise ValueError("jog --keys needs an interactive terminal")
    jog = KeyJog(axes, speed)
    print("arrows: drive (→ ← trolley, ↑ ↓ bridge) while held · space: stop · q: quit", file=out, flush=True)
    shown = None
    with _cbreak(fd):
        last = None
        next_send = 0.0
        while not jog.quit:
            ready, _, _ = select.select([fd], [], [], refresh_s() / 2)
            now = time.monotonic()
            if ready:
                for key in split_keys(os.read(fd, 64)):
                    jog.press(key, now)
            deflections = jog.deflections(now)
            if deflections != last or now >= next_send:
                send(deflections)
                last, next_send = deflections, now + refresh_s()
            line = "  ".join(f"{a} {d:+.2f}" for a, d in zip(axes, deflections, strict=True)) + \
                (f"  ({jog.note})" if jog.note else "")
            if line != shown:
                out.write("\r\x1b[K" + line)
                out.flush()
                shown = line
    out.write("\n")
