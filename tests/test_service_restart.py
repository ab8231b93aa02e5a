"""The state a restarted gateway comes up in, and that the documents say so.

A daemon that dies or hangs (watchdog SIGABRT, SIGKILL, a crash) stops sending commands; if the drive was
enabled, its own watchdog trips and latches COMMAND_TIMEOUT. The restarted gateway reads that latched fault
and comes up FAULT, naming it: the operator learns that a watchdog, not they, stopped the crane, and
acknowledges it with `reset` before `enable` (CiA 402's fault reset). A drive that was disabled has nothing
latched: the restart comes up DISABLED. The systemd unit, docs/SERVICE.md §5, docs/SAFETY.md and the README
must say exactly this; the last test fails when one of them disagrees with what the code does.
"""

from __future__ import annotations

import asyncio
import re
import time
import uuid
from pathlib import Path

import can
import pytest

from cranegw.config import Config, with_overrides
from cranegw.daemon.daemon import GatewayDaemon
from cranegw.gateway import Gateway, GatewayState
from devtools.harness import RecordingRig
from sim_drive.shell import DriveShell

ROOT = Path(__file__).resolve().parents[1]


def _restarted_core(enabled: bool) -> RecordingRig:
    """Gateway and drive cores: the gateway (enabled or not) dies for 1 s while the drive's clock runs on, then
    a fresh `Gateway`, as the restarted process builds it, on the same drive and clock."""
    rig = RecordingRig()
    rig.run(0.05)
    if enabled:
        assert rig.request("enable")["ok"]
        rig.run(0.5)
    for _ in range(round(1.0 / rig.period)):     # no commands: only the drive's physics and watchdog run
        rig.drive.advance(rig.period)
        rig.drive.watchdog(rig.drive.t)
        rig.k += 1
    rig.gw = Gateway(rig.cfg)
    rig.run(0.05)
    return rig


def test_a_gateway_restarted_after_dying_enabled_comes_up_fault_with_the_drive_watchdog_named():
    rig = _restarted_core(enabled=True)
    assert rig.state is GatewayState.FAULT
    assert rig.gw.fault == "drive reports FAULT (COMMAND_TIMEOUT)"
    assert rig.drive.force == 0.0 and rig.records[-1]["enable"] is False
    refused = rig.request("enable")
    assert not refused["ok"] and "reset first" in refused["error"]
    assert rig.request("reset")["ok"] and rig.state is GatewayState.DISABLED
    rig.run(0.1)
    assert rig.drive.state == "DISABLED" and rig.drive.force == 0.0      # nothing moved by itself
    assert rig.request("enable")["ok"] and rig.state is GatewayState.HOLDING


def test_a_restarted_gateway_ticking_before_the_drive_s_status_is_in_cannot_acknowledge_its_fault():
    """A command with DriveEnable = 0 clears a latched drive fault: sent before the gateway has seen the
    fault (its first ticks, before the first status frame), it would clear COMMAND_TIMEOUT unseen and the
    restart would come up DISABLED (found in the systemd VM, in lockstep: SIGKILL mid-move)."""
    rig = RecordingRig()
    rig.run(0.05)
    assert rig.request("enable")["ok"]
    rig.run(0.5)
    for _ in range(round(1.0 / rig.period)):
        rig.drive.advance(rig.period)
        rig.drive.watchdog(rig.drive.t)
        rig.k += 1
    assert rig.drive.state == "FAULT"
    rig.gw = Gateway(rig.cfg)
    for k in range(5):                               # ticks with no frame received yet
        frames, _ = rig.gw.tick(rig.t + k * rig.period)
        assert frames == []
    rig.k += 5
    rig.run(0.05)
    assert rig.state is GatewayState.FAULT and rig.gw.fault == "drive reports FAULT (COMMAND_TIMEOUT)"


def test_a_gateway_restarted_after_dying_disabled_comes_up_disabled():
    rig = _restarted_core(enabled=False)
    assert rig.state is GatewayState.DISABLED and rig.gw.fault is None
    assert rig.request("enable")["ok"] and rig.state is GatewayState.HOLDING


# ---- the same through the shells, in lockstep (as the systemd VM runs them) ----------------------------------

# short waits so that the test is quick: the drive trips after 0.5 s of wall time without a command
LOCKSTEP = {"daemon": {"tick_source": "lockstep", "lockstep_wait_s": 0.1},
            "sim": {"lockstep_command_timeout_s": 0.5, "lockstep_resend_s": 0.2}}


async def _until(condition, wall_s: float = 20.0) -> bool:
    deadline = time.monotonic() + wall_s
    while not condition() and time.monotonic() < deadline:
        await asyncio.sleep(0.005)
    return condition()


def _bus(channel: str) -> can.BusABC:
    return can.Bus(interface="virtual", channel=channel, receive_own_messages=False)


@pytest.mark.parametrize("enabled", [True, False])
def test_a_lockstep_drive_trips_on_wall_time_so_a_restart_comes_up_as_documented(enabled):
    cfg = with_overrides(Config(), **LOCKSTEP)
    expected = _restarted_core(enabled)

    async def scenario() -> tuple[GatewayDaemon, str]:
        channel = f"restart-{uuid.uuid4().hex[:8]}"
        drive = DriveShell(cfg, _bus(channel), lockstep=True)
        drive_task = asyncio.create_task(drive.run())
        first = GatewayDaemon(cfg, _bus(channel))
        task = asyncio.create_task(first.run())
        assert await _until(lambda: first.gateway.ready() and first.ticks > 10)
        if enabled:
            assert first.request("enable")["ok"]
            assert await _until(lambda: drive.node.state == "ENABLED")
        first.stop()                                # the process is gone: no more commands
        await task
        await asyncio.sleep(1.0)                    # past the drive's 0.5 s, as systemd's RestartSec would be
        drive_state = drive.node.state
        second = GatewayDaemon(cfg, _bus(channel))
        task = asyncio.create_task(second.run())
        try:
            assert await _until(lambda: second.gateway.ready() and second.ticks > 10)
        finally:
            second.stop()
            await task
            drive.stop()
            await drive_task
        return second, drive_state

    second, drive_state = asyncio.run(scenario())
    assert drive_state == ("FAULT" if enabled else "DISABLED")
    assert second.gateway.state is expected.state
    assert second.gateway.fault == expected.gw.fault


# ---- the documents ------------------------------------------------------------------------------------------

def _blocks(path: Path) -> list[str]:
    """Paragraphs, list items and comment blocks, each on one line."""
    text = path.read_text(encoding="utf-8")
    if path.suffix == ".service":
        text = "\n".join(line.lstrip("# ") if line.startswith("#") else "" for line in text.splitlines())
    blocks = re.split(r"\n\s*\n|\n(?=\s*- )|\n(?=\|)", text)
    return [" ".join(block.split()) for block in blocks if block.strip()]


def _section(blocks: list[str], heading: str) -> list[str]:
    start = blocks.index(heading)
    end = next((i for i in range(start + 1, len(blocks)) if blocks[i].startswith("## ")), len(blocks))
    return blocks[start + 1:end]


def test_the_unit_service_md_safety_md_and_the_readme_state_the_restart_state_the_code_gives():
    enabled, disabled = _restarted_core(enabled=True), _restarted_core(enabled=False)
    documents = {
        "systemd/cranegw@.service": _blocks(ROOT / "systemd/cranegw@.service"),
        "docs/SERVICE.md §5": _section(_blocks(ROOT / "docs/SERVICE.md"), "## 5. Service"),
        "docs/SAFETY.md": _blocks(ROOT / "docs/SAFETY.md"),
        "README.md": _blocks(ROOT / "README.md"),
    }
    for name, blocks in documents.items():
        statements = [b for b in blocks if re.search(r"restart", b, re.I) and "comes up" in b]
        assert statements, f"{name}: no statement of what a restarted gateway comes up in"
        for statement in statements:
            assert f"comes up {enabled.state.value}" in statement, (name, statement)
            assert enabled.gw.fault in statement, (name, statement)
            assert disabled.state.value in statement and "reset" in statement, (name, statement)
        for block in blocks:                         # the old claim ("a restart comes up DISABLED") is gone
            assert not re.search(r"always (starts|comes up) DISABLED", block), (name, block)
            if re.search(r"restart", block, re.I) and re.search(r"(starts|comes up)[^.]* DISABLED", block):
                assert enabled.gw.fault in block, (name, block)
