"""Drive protocols: the frames between the gateway and its drives and sensors, one plugin per protocol.

`create(cfg)` builds the protocol `cfg.protocol` names. A new protocol subclasses
`cranegw.protocol.base.DriveProtocol` and is listed in `PLUGINS` (and in the config's `PROTOCOLS`).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

from cranegw.config import Config
from cranegw.protocol.base import DriveProtocol

# protocol name → "module:class", imported when first used
PLUGINS = {"dbc": "cranegw.protocol.dbc.protocol:DbcProtocol",
           "canopen": "cranegw.protocol.canopen.protocol:CanopenProtocol"}


def protocol_class(name: str) -> type[DriveProtocol]:
    try:
        module, _, cls = PLUGINS[name].partition(":")
    except KeyError:
        raise ValueError(f"unknown drive protocol {name!r} (known: {', '.join(PLUGINS)})") from None
    return getattr(importlib.import_module(module), cls)


def create(cfg: Config) -> DriveProtocol:
    """The gateway side of the configured drive protocol."""
    return protocol_class(cfg.protocol)(cfg)


def describes_frames(cfg: Config) -> bool:
    """The configured protocol reads frames in its own words (`DriveProtocol.describe`), for the log."""
    return protocol_class(cfg.protocol).describe is not DriveProtocol.describe


def frame_describer(cfg: Config) -> Callable[[int, bytes], dict[str, Any] | None] | None:
    """The configured protocol's `describe`, or None when it adds nothing to a raw frame."""
    return protocol_class(cfg.protocol)(cfg).describe if describes_frames(cfg) else None
