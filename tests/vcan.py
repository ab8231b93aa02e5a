"""Kernel SocketCAN availability probe for tests marked ``vcan``.

The conftest hook skips every ``vcan`` test with the reason returned here, so a test only has to carry
``@pytest.mark.vcan``. Inside ``scripts/vcan-vm`` the probe succeeds and the tests run.
"""

import functools
import signal
import socket
import subprocess

VCAN_CHANNEL = "vcan0"

_HOW_TO = (
    "run them in a VM with `scripts/vcan-vm .venv/bin/pytest -m vcan`, or on a CAN-capable kernel after "
    f"`modprobe vcan; ip link add dev {VCAN_CHANNEL} type vcan; ip link set up {VCAN_CHANNEL}`"
)


@functools.cache
def vcan_unavailable_reason() -> str | None:
    """Why kernel SocketCAN on ``vcan0`` cannot be used here, or None when it can."""
    if not hasattr(socket, "AF_CAN"):
        return f"this Python has no socket.AF_CAN; {_HOW_TO}"
    try:
        probe = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as error:
        return f"kernel has no SocketCAN (AF_CAN socket: {error}); {_HOW_TO}"
    with probe:
        try:
            probe.bind((VCAN_CHANNEL,))
        except OSError as error:
            return f"no CAN interface {VCAN_CHANNEL} ({error}); {_HOW_TO}"
    return None


def stop_daemon_and_drive(daemon: subprocess.Popen, drive: subprocess.Popen) -> None:
    """SIGTERM both (the daemon first), wait for each (killed after 60 s) and print its stderr's tail, which
    pytest shows when the test failed."""
    for proc in (daemon, drive):
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
    for name, proc in (("daemon", daemon), ("drive", drive)):
        try:
            _, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
        print(f"--- {name} (exit {proc.returncode}) stderr:\n{err[-4000:]}")
