"""Drive protocols: the frames between the gateway and its drives and sensors, one plugin per protocol.

`create(cfg)` builds the protocol `cfg.protocol` names. A new protocol subclasses
`cranegw.protocol.base.DriveProtocol` and is listed in `PLUGINS` (and in the config's `PROTOCOLS`).
"""

from __future__ import annotations

import importlib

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
