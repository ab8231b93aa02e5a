"""The metadata at the start of every log file: the software versions and the whole config."""

from __future__ import annotations

import json
import sys
from importlib.metadata import PackageNotFoundError, version
from typing import Any

from cranegw.config import config_to_mapping


def software_versions() -> dict[str, str]:
    out = {"python": sys.version.split()[0]}
    for dist in ("cranegw", "python-can", "mcap", "zstandard", "cantools", "numpy"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = "not installed"
    return out


def _flatten(mapping: dict, prefix: str = "") -> dict[str, str]:
    out: dict[str, str] = {}
    for key, value in mapping.items():
        if isinstance(value, dict) and value:
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = json.dumps(value)
    return out


def run_metadata(config: Any | None = None) -> dict[str, dict[str, str]]:
    """MCAP metadata for the start of every file: software versions and (if given) the whole config.

    The config is flattened to `section.key` → JSON value (readable as a table in Foxglove's metadata
    view; `config_from_metadata` turns it back into the mapping).
    """
    meta = {"cranegw.version": software_versions()}
    if config is not None:
        meta["cranegw.config"] = {"source": json.dumps(config.source), **_flatten(config_to_mapping(config))}
    return meta


def config_from_metadata(metadata: dict[str, dict[str, str]]) -> dict:
    """The config mapping stored by `run_metadata` (feed it to `cranegw.config.config_from_mapping`)."""
    out: dict = {}
    for key, value in metadata["cranegw.config"].items():
        if key == "source":
            continue
        *parents, leaf = key.split(".")
        node = out
        for parent in parents:
            node = node.setdefault(parent, {})
        node[leaf] = json.loads(value)
    return out
