"""sd_notify client against a real AF_UNIX datagram socket standing in for systemd."""

from __future__ import annotations

import asyncio
import contextlib
import os
import re
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from cranegw.daemon import sdnotify
from cranegw.gateway import GatewayState
from devtools.harness import running


@pytest.fixture
def systemd_socket(tmp_path: Path) -> Iterator[tuple[socket.socket, dict[str, str]]]:
    """A bound datagram socket and the environment systemd would give the service."""
    path = tmp_path / "notify"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(str(path))
        sock.settimeout(2.0)
        yield sock, {"NOTIFY_SOCKET": str(path)}


@pytest.mark.parametrize(
    ("send", "expected"),
    [
        (sdnotify.ready, b"READY=1"),
        (sdnotify.watchdog, b"WATCHDOG=1"),
        (sdnotify.stopping, b"STOPPING=1"),
        (lambda env: sdnotify.status("ENABLED x=0.412 m", env), b"STATUS=ENABLED x=0.412 m"),
    ],
)
def test_each_message_arrives_as_one_datagram(systemd_socket, send, expected):
    sock, env = systemd_socket
    assert send(env) is True
    assert sock.recv(4096) == expected


def test_status_folds_newlines_so_it_cannot_inject_assignments(systemd_socket):
    sock, env = systemd_socket
    assert sdnotify.status("FAULT encoder timeout\nREADY=1", env)
    assert sock.recv(4096) == b"STATUS=FAULT encoder timeout READY=1"


def test_reads_process_environment_by_default(systemd_socket, monkeypatch):
    sock, env = systemd_socket
    monkeypatch.setenv("NOTIFY_SOCKET", env["NOTIFY_SOCKET"])
    assert sdnotify.ready()
    assert sock.recv(4096) == b"READY=1"


def test_abstract_namespace_address():
    name = f"cranegw-test-{os.getpid()}-{time.monotonic_ns()}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(b"\0" + name.encode())
        sock.settimeout(2.0)
        assert sdnotify.watchdog({"NOTIFY_SOCKET": "@" + name})
        assert sock.recv(4096) == b"WATCHDOG=1"


@pytest.mark.parametrize("value", [None, "", "relative/notify", "@"])
def test_no_op_without_a_valid_notify_socket(value):
    env = {} if value is None else {"NOTIFY_SOCKET": value}
    assert sdnotify.notify_address(env) is None
    assert sdnotify.ready(env) is False


def test_vanished_socket_is_reported_not_raised(tmp_path):
    assert sdnotify.watchdog({"NOTIFY_SOCKET": str(tmp_path / "gone")}) is False


def test_full_receiver_queue_never_blocks_the_sender(systemd_socket):
    """Nobody reads: the kernel queue fills and sends must fail fast instead of stalling the loop."""
    _, env = systemd_socket
    results: list[bool] = []
    sender = threading.Thread(
        target=lambda: results.extend(sdnotify.watchdog(env) for _ in range(2000)), daemon=True
    )
    sender.start()
    sender.join(timeout=10.0)
    assert not sender.is_alive(), "a send blocked on the full queue"
    assert results[0] is True
    assert results[-1] is False


@pytest.mark.parametrize(
    ("env", "expected_s"),
    [
        ({"WATCHDOG_USEC": "2000000"}, 2.0),
        ({"WATCHDOG_USEC": "500000", "WATCHDOG_PID": "4242"}, 0.5),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "4243"}, None),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "self"}, None),
        ({"WATCHDOG_USEC": "0"}, None),
        ({"WATCHDOG_USEC": "-5"}, None),
        ({"WATCHDOG_USEC": "2s"}, None),
        ({}, None),
    ],
)
def test_watchdog_timeout(env, expected_s):
    assert sdnotify.watchdog_timeout_s(env, pid=4242) == expected_s


def test_the_status_line_follows_the_state_through_enable_move_fault_and_reset(systemd_socket, monkeypatch):
    """`systemctl status` shows STATUS=: sent before READY, at READY, and again on every change."""
    sock, env = systemd_socket
    monkeypatch.setenv("NOTIFY_SOCKET", env["NOTIFY_SOCKET"])
    monkeypatch.delenv("WATCHDOG_USEC", raising=False)

    async def scenario() -> None:
        async with running() as p:
            await p.enable()
            await p.until(lambda: p.gw.state is GatewayState.HOLDING)
            assert p.daemon.request("move", 0.3)["ok"]
            assert await p.until(lambda: p.gw.state is GatewayState.HOLDING, 60.0)
            assert p.daemon.request("estop")["ok"]
            assert p.daemon.request("reset")["ok"]
            await p.run_for(0.05)

    asyncio.run(scenario())
    sock.settimeout(0.2)
    messages = []
    with contextlib.suppress(TimeoutError):
        while True:
            messages.append(sock.recv(4096).decode())
    statuses = [m.removeprefix("STATUS=") for m in messages if m.startswith("STATUS=")]
    assert statuses[0] == "starting: waiting for the first frames of the encoder, swing sensor"
    assert messages.index("READY=1") == 1
    assert statuses[1] == "DISABLED"
    assert re.fullmatch(r"HOLDING at -?0\.000\d m", statuses[2]), statuses
    assert statuses[3:] == ["MOVING to 0.3000 m", "HOLDING at 0.3000 m",
                            "FAULT: emergency stop requested by the operator; reset to clear", "DISABLED"]
