"""`cranegw-hub`: a loopback CAN hub for separate processes on a kernel without CAN (python-can-remote, with
TCP_NODELAY: see cranegw.io.hub)."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from can_remote import DEFAULT_PORT

from cranegw.cli.exitcodes import ExitCode
from cranegw.io.hub import serve


def tcp_port(text: str) -> int:
    """argparse type: a TCP port 1 … 65535."""
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"a TCP port is 1 … 65535: {text!r}")
    return port


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cranegw-hub", description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1", help="listen address (loopback only: 127.0.0.1 or ::1)")
    parser.add_argument("--port", type=tcp_port, default=DEFAULT_PORT, help=f"TCP port ({DEFAULT_PORT})")
    parser.add_argument("--channel", default="cranegw-hub", help="name of the virtual bus behind the hub")
    args = parser.parse_args(argv)
    if args.host not in ("127.0.0.1", "::1", "localhost"):
        parser.error("the hub serves loopback only")
    logging.basicConfig(level=logging.WARNING)
    try:
        serve(args.host, args.port, args.channel)
    except OSError as exc:
        print(f"cranegw-hub: cannot listen on {args.host} port {args.port}: {exc.strerror or exc}", file=sys.stderr)
        return ExitCode.UNAVAILABLE
    return ExitCode.OK


if __name__ == "__main__":
    sys.exit(main())
