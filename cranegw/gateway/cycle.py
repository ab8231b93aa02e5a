"""Semi-automatic cycles (OPC 40020 SEMIAUTOMATIC, PRESET_DESTINATION): a target list run entry by entry.

The room of its own beside the automatic move and manual mode: `CycleMode` keeps the cycle's entries, their
states (pending, active, reached, skipped with the reason), the round of a repeated cycle and the phase of the
active entry, with time passed in. Every leg goes through the gateway's one way a motion starts
(`CycleHost.start_leg`); the gateway calls the room on the cycle's requests (`start`, `confirm`, `pause`,
`resume`, `skip`, `stop`), once per tick (`update`) and when the crane leaves the cycle's hands (`end`: a
fault, the drive disabled, the operator's manual takeover).

An entry is active while the leg to it runs (or is paused), reached once the leg is done and settled; its dwell
and its wait for confirmation follow at rest. Before a cycle starts, every leg is checked (`CycleHost.
leg_problem`: the travel and hoist limits and the zones, each leg from the previous entry's target, the first
from where the crane is, and with a repeat the leg back to the first entry): a bad cycle is refused whole,
naming the entry and the reason.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from cranegw.config.cycle import Cycle, CycleEntry, entry_label
from cranegw.gateway.events import Reply

PENDING, ACTIVE, REACHED, SKIPPED = "pending", "active", "reached", "skipped"
ENTRY_STATES = (PENDING, ACTIVE, REACHED, SKIPPED)
# the phase of the active entry
TRAVELLING, DWELLING, CONFIRMING, PAUSED, SKIPPING = "travelling", "dwelling", "confirming", "paused", "skipping"
# what became of the cycle
RUNNING, DONE, STOPPED, ENDED = "running", "done", "stopped", "ended"
SKIPPED_BY_OPERATOR = "skipped by the operator"
STOPPED_BY_OPERATOR = "stopped by the operator"


class CycleHost(Protocol):
    """What the room needs of the gateway."""

    def start_leg(self, now: float, targets: tuple[float, ...], rope_length_m: float | None, why: str) -> Reply:
        """Plan and start the leg to `targets` (m) with the rope to `rope_length_m`, or refuse it (naming why)."""

    def leg_done(self, now: float) -> bool:
        """The leg's last phase is issued and the settle rule says settled."""

    def leg_problem(self, start: tuple[float, ...], start_rope_m: float | None, targets: tuple[float, ...],
                    rope_length_m: float | None) -> str | None:
        """Why the leg from `start` to `targets` cannot be planned (limits, zones), None when it can."""

    def anti_sway_stop(self, now: float, why: str) -> str:
        """The controlled anti-sway stop; what it does."""


@dataclass
class EntryState:
    """One entry of the cycle in force and what became of it in this round."""

    entry: CycleEntry
    state: str = PENDING
    reason: str | None = None
    reached_at_s: float | None = None      # the gateway's clock
    left_at_s: float | None = None         # the dwell (and confirmation) over, on to the next
    swing_at_arrival_deg: float | None = None


class CycleMode:
    """The cycle in force (or the last one, for the status), for a crane whose hook hangs from
    `suspension_height_m` (m above the floor) on a rope of `rope_length_m` when it has no hoist."""

    def __init__(self, axes: Sequence[str], suspension_height_m: float, rope_length_m: float,
                 event: Callable[[float, str, dict[str, Any]], None]):
        self.axes = tuple(axes)
        self.suspension_height_m = suspension_height_m
        self.fixed_rope_m = rope_length_m
        self._emit = event
        self.cycle: Cycle | None = None
        self.entries: list[EntryState] = []
        self.result: str | None = None        # RUNNING, DONE, STOPPED, ENDED
        self.reason: str | None = None        # why it stopped or ended
        self.round = 0
        self.index = 0                        # the active entry (from 0)
        self.phase: str | None = None
        self._paused_from: str | None = None
        self._dwell_until = 0.0
        self._dwell_left_s = 0.0
        self.started_at_s: float | None = None
        self.reached_total = 0
        self.skipped_total = 0

    @property
    def running(self) -> bool:
        return self.result == RUNNING

    def rope_of(self, entry: CycleEntry) -> float | None:
        return entry.rope_at(self.suspension_height_m)

    # ---- requests -----------------------------------------------------------------------------------

    def start(self, now: float, cycle: Cycle, host: CycleHost, here: tuple[float, ...], rope_m: float | None) -> Reply:
        """Check every leg, then start the first from `here` (m, the rope at `rope_m`); refused whole naming the
        entry and the reason."""
        if self.running:
            return Reply(False, f"cycle {self.cycle.name} is running: stop it first")
        for i, start, start_rope in self._legs(cycle, 0, here, rope_m, cycle.repeat > 1):
            entry = cycle.entries[i]
            problem = host.leg_problem(start, start_rope, entry.position_m, self.rope_of(entry))
            if problem is not None:
                return Reply(False, f"cycle {cycle.name} refused: {entry_label(i + 1, entry.name)}: {problem}")
        self.cycle, self.result, self.reason, self.round = cycle, RUNNING, None, 1
        self.started_at_s = now
        self.entries = [EntryState(entry) for entry in cycle.entries]
        self._event(now, f"cycle {cycle.name}: started, {len(cycle.entries)} entries, {cycle.repeat} round(s)",
                    {"cycle": cycle.name, "repeat": cycle.repeat, "entries": len(cycle.entries), "state": RUNNING})
        self._begin(now, 0, host)
        if not self.running:
            return Reply(False, f"cycle {cycle.name} refused: {self.reason}")
        return Reply(True, f"cycle {cycle.name}: {len(cycle.entries)} entries, {cycle.repeat} round(s); "
                           f"{self._label()} active")

    def confirm(self, now: float, host: CycleHost) -> Reply:
        if not self.running:
            return Reply(False, "no cycle is running")
        if self.phase != CONFIRMING:
            return Reply(False, f"{self._label()} is {self._phase_text(now)}: nothing waits for a confirmation")
        label = self._label()
        self._event(now, f"cycle {self.cycle.name}: {label} confirmed", self._data(self.index, REACHED))
        self._next(now, host)
        return Reply(True, f"{label} confirmed")

    def pause(self, now: float, host: CycleHost) -> Reply:
        if not self.running:
            return Reply(False, "no cycle is running")
        if self.phase == PAUSED:
            return Reply(True, f"already paused at {self._label()}")
        what = ""
        if self.phase in (TRAVELLING, SKIPPING):
            what = ": " + host.anti_sway_stop(now, "cycle paused")
        elif self.phase == DWELLING:
            self._dwell_left_s = max(0.0, self._dwell_until - now)
        self._paused_from, self.phase = self.phase, PAUSED
        self._event(now, f"cycle {self.cycle.name}: paused at {self._label()}", self._data(self.index))
        return Reply(True, f"paused at {self._label()}{what}")

    def resume(self, now: float, host: CycleHost, holding: bool) -> Reply:
        if not self.running:
            return Reply(False, "no cycle is running")
        if self.phase != PAUSED:
            return Reply(False, f"not paused: {self._label()} is {self._phase_text(now)}")
        if not holding:
            return Reply(False, "the pause's anti-sway stop is still under way: resume once HOLDING")
        resumed = self._paused_from
        if resumed == TRAVELLING:
            entry = self.cycle.entries[self.index]
            reply = host.start_leg(now, entry.position_m, self.rope_of(entry), self._why())
            if not reply.ok:
                return Reply(False, f"{self._label()}: the leg cannot be re-planned from here: {reply.message}")
        self.phase = resumed
        self._event(now, f"cycle {self.cycle.name}: resumed at {self._label()}", self._data(self.index))
        if resumed == DWELLING:
            self._dwell_until = now + self._dwell_left_s
        elif resumed == SKIPPING:
            self._next(now, host)
        return Reply(True, f"resumed at {self._label()}")

    def skip(self, now: float, host: CycleHost) -> Reply:
        """The active entry skipped: from its leg (or a pause of it) with the anti-sway stop, then the next entry
        once at rest; from its dwell or its wait, on to the next at once (it was reached)."""
        if not self.running:
            return Reply(False, "no cycle is running")
        label = self._label()
        travelling = self.phase == TRAVELLING or (self.phase == PAUSED and self._paused_from == TRAVELLING)
        if self.phase == SKIPPING or (self.phase == PAUSED and self._paused_from == SKIPPING):
            return Reply(False, f"{label} is being skipped already")
        if travelling:
            what = host.anti_sway_stop(now, "entry skipped") if self.phase == TRAVELLING else "at rest"
            self._mark(now, self.index, SKIPPED, SKIPPED_BY_OPERATOR)
            self.phase = SKIPPING
            return Reply(True, f"{label} skipped: {what}; the next entry once at rest")
        self._event(now, f"cycle {self.cycle.name}: {label}: its dwell or wait cut short by the operator",
                    self._data(self.index, REACHED))
        self._next(now, host)
        return Reply(True, f"{label}: on to the next entry")

    def stop(self, now: float) -> None:
        """The operator's stop ends the cycle (the gateway's anti-sway stop follows)."""
        if self.running:
            self._finish(now, STOPPED, STOPPED_BY_OPERATOR)

    def end(self, now: float, reason: str) -> None:
        """The crane left the cycle's hands (a fault, the drive disabled, a manual takeover): the cycle ends, the
        rest skipped with the reason."""
        if self.running:
            self._finish(now, ENDED, reason)

    # ---- the tick -----------------------------------------------------------------------------------

    def update(self, now: float, host: CycleHost, holding: bool, swing_deg: float | None) -> None:
        """Once per tick, after the control law's update: an arrival (`swing_deg`, the measured swing magnitude),
        the dwell's end, a skip's stop at rest."""
        if not self.running:
            return
        if self.phase == TRAVELLING and host.leg_done(now):
            entry = self.cycle.entries[self.index]
            self._mark(now, self.index, REACHED, None, swing_deg)
            self._dwell_until = now + entry.dwell_s
            self.phase = DWELLING
        if self.phase == DWELLING and now >= self._dwell_until - 1e-9:
            if self.cycle.entries[self.index].confirm:
                self.phase = CONFIRMING
                self._event(now, f"cycle {self.cycle.name}: {self._label()} waits for the operator's confirmation",
                            self._data(self.index, REACHED, waiting=True))
            else:
                self._next(now, host)
        elif self.phase == SKIPPING and holding:
            self._next(now, host)

    # ---- for the status, the record and the scene ---------------------------------------------------

    def targets(self) -> tuple[tuple[float, float, float], ...]:
        """Each entry's target point (x, y, z: m, y 0 on a one-axis crane, z the hook's height above the floor)."""
        if self.cycle is None:
            return ()
        points = []
        for entry in self.cycle.entries:
            rope = self.rope_of(entry)
            x = entry.position_m[0]
            y = entry.position_m[1] if len(entry.position_m) > 1 else 0.0
            points.append((x, y, self.suspension_height_m - (self.fixed_rope_m if rope is None else rope)))
        return tuple(points)

    def status(self, now: float | None = None) -> dict[str, Any]:
        """The `cycle` section of the status (`{"state": None}` before the first cycle; the last one's once over);
        `now` (s) for the dwell left."""
        cycle = self.cycle
        if cycle is None:
            return {"state": None}
        entries = []
        for i, st in enumerate(self.entries, 1):     # one list: the metrics read it from their own thread
            entries.append({"index": i, "name": st.entry.name, "state": st.state, "reason": st.reason,
                            "reached_at_s": st.reached_at_s, "left_at_s": st.left_at_s,
                            "swing_at_arrival_deg": st.swing_at_arrival_deg})
        running = self.running
        dwelling = running and self.phase == DWELLING and now is not None
        return {"name": cycle.name, "state": self.result, "reason": self.reason, "repeat": cycle.repeat,
                "round": self.round, "active": self.index + 1 if running else None,
                "phase": self.phase if running else None,
                "dwell_left_s": max(0.0, self._dwell_until - now) if dwelling else None,
                "started_at_s": self.started_at_s, "reached_total": self.reached_total,
                "skipped_total": self.skipped_total, "entries": entries}

    def remaining_legs(self) -> list[tuple[int, tuple[float, ...], float | None]]:
        """The legs still to come after the active entry's (entry index from 0, its start, the rope there), as
        `start` checks them: a zone added now must leave every one of them a path."""
        if not self.running:
            return []
        cycle, index = self.cycle, self.index
        previous = cycle.entries[index]
        return self._legs(cycle, index + 1, previous.position_m, self.rope_of(previous),
                          self.round < cycle.repeat)

    # ---- inside ----------------------------------------------------------------------------------------

    def _event(self, now: float, message: str, data: dict[str, Any]) -> None:
        """An event of kind cycle; a value that does not exist is left out (a logged key has one type)."""
        self._emit(now, message, {key: value for key, value in data.items() if value is not None})

    def _legs(self, cycle: Cycle, first: int, here: tuple[float, ...], rope_m: float | None, again: bool
              ) -> list[tuple[int, tuple[float, ...], float | None]]:
        """The legs to entries `first` … last, the first from `here` (rope `rope_m`), each next from the entry
        before; with `again` (a round follows) the leg back to the first entry too."""
        legs = []
        for i in range(first, len(cycle.entries)):
            before = cycle.entries[i - 1] if i > first else None
            legs.append((i, here if before is None else before.position_m,
                         rope_m if before is None else self.rope_of(before)))
        if again and len(cycle.entries) > 1:
            legs.append((0, cycle.entries[-1].position_m, self.rope_of(cycle.entries[-1])))
        return legs

    def _label(self, index: int | None = None) -> str:
        index = self.index if index is None else index
        return entry_label(index + 1, self.cycle.entries[index].name)

    def _why(self) -> str:
        """The wording of the leg's target events (`start_leg` fills in {old} and {new})."""
        text = f"cycle {self.cycle.name}, round {self.round}: {self._label()}".replace("{", "{{").replace("}", "}}")
        return text + ": target {old} → {new:g} m"

    def _phase_text(self, now: float) -> str:
        if self.phase == DWELLING:
            return f"dwelling ({max(0.0, self._dwell_until - now):.1f} s left)"
        return self.phase or "idle"

    def _data(self, index: int, state: str | None = None, **more: Any) -> dict[str, Any]:
        entry = self.cycle.entries[index]
        return {"cycle": self.cycle.name, "round": self.round, "index": index + 1, "entry": entry.name,
                "state": state or self.entries[index].state, **more}

    def _mark(self, now: float, index: int, state: str, reason: str | None, swing_deg: float | None = None) -> None:
        st = self.entries[index]
        st.state, st.reason = state, reason
        if state == REACHED:
            st.reached_at_s, st.swing_at_arrival_deg = now, swing_deg
            self.reached_total += 1
        elif state == SKIPPED:
            self.skipped_total += 1
        text = f"cycle {self.cycle.name}: {self._label(index)} {state}" + (f": {reason}" if reason else "")
        self._event(now, text, {**self._data(index, state), "reason": reason, "swing_deg": swing_deg})

    def _begin(self, now: float, index: int, host: CycleHost) -> None:
        """The leg to entry `index` (from 0) starts; refused, the cycle ends there."""
        self.index = index
        entry = self.cycle.entries[index]
        self._mark(now, index, ACTIVE, None)
        reply = host.start_leg(now, entry.position_m, self.rope_of(entry), self._why())
        if not reply.ok:
            self._finish(now, ENDED, f"{self._label()}: the leg was refused: {reply.message}")
            return
        self.phase = TRAVELLING

    def _next(self, now: float, host: CycleHost) -> None:
        if self.entries[self.index].state == REACHED:
            self.entries[self.index].left_at_s = now
        index = self.index + 1
        if index == len(self.cycle.entries):
            if self.round == self.cycle.repeat:
                self._finish(now, DONE, None)
                return
            self.round += 1
            self.entries = [EntryState(entry) for entry in self.cycle.entries]
            self._event(now, f"cycle {self.cycle.name}: round {self.round} of {self.cycle.repeat}",
                        {"cycle": self.cycle.name, "round": self.round, "state": RUNNING})
            index = 0
        self._begin(now, index, host)

    def _finish(self, now: float, result: str, reason: str | None) -> None:
        """The cycle is over: the active entry (unless reached) and every pending one skipped with the reason."""
        for i, st in enumerate(self.entries):
            if st.state == ACTIVE or st.state == PENDING:
                self._mark(now, i, SKIPPED, reason)
        if self.entries[self.index].state == REACHED and self.entries[self.index].left_at_s is None:
            self.entries[self.index].left_at_s = now
        self.result, self.reason, self.phase = result, reason, None
        self._event(now, f"cycle {self.cycle.name}: {result}" + (f": {reason}" if reason else ""),
                    {"cycle": self.cycle.name, "round": self.round, "state": result, "reason": reason})
