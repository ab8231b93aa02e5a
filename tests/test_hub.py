"""`cranegw-hub` as the installed entry point: a port it cannot have is one line naming it, not a traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from cranegw.cli.exitcodes import ExitCode
from cranegw.io.hub import running_hub

HUB = str(Path(sys.executable).parent / "cranegw-hub")


def test_a_port_in_use_is_named_and_the_hub_exits_unavailable():
    with running_hub() as channel:
        port = channel.rsplit(":", 1)[1].strip("/")
        result = subprocess.run([HUB, "--port", port], capture_output=True, text=True, timeout=60)
    assert result.returncode == ExitCode.UNAVAILABLE, result.stderr
    assert result.stderr == f"cranegw-hub: cannot listen on 127.0.0.1 port {port}: Address already in use\n"


def test_an_invalid_port_is_a_usage_error():
    for port in ("99999", "0", "http"):
        result = subprocess.run([HUB, "--port", port], capture_output=True, text=True, timeout=60)
        assert result.returncode == ExitCode.USAGE, result.stderr
        assert "Traceback" not in result.stderr and "--port: " in result.stderr
