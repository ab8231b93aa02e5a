"""The gateway: state machine, supervision and axes behind a drive protocol, a tick at a time, no I/O."""

from cranegw.gateway.events import Event, Reply
from cranegw.gateway.gateway import Gateway
from cranegw.gateway.state import GatewayState

__all__ = ["Event", "Gateway", "GatewayState", "Reply"]
