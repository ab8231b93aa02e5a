"""What the robotics viewers demand of our logs, checked from Python (tests, not installed).

- `schema_problems`: a JSON schema by the rules of the parser that Foxglove and Lichtblick apply to a
  `jsonschema` channel (`parseJsonSchema` of their mcap-support package): an object has `properties`;
  a property has one `type` of boolean, string, number, integer, object or array (or a `oneOf` of
  numeric `const`s, an enumeration); a string's `contentEncoding` is absent or base64; an array has
  `items` of one of those types (a string item without an encoding). The parser refuses the whole
  channel on the first breach. On top of that, only keywords from `KEYWORDS`: those the parser reads,
  annotations, and the validation keywords our messages meet exactly (not `multipleOf`, which rounded
  binary floats break, nor anything a strict validator such as Ajv would not know).
- `channel_schemas` and `violations`: every message of a log validated by python-jsonschema against the
  schema its file carries (the frames of a protobuf block, as the reader gives them back, against
  `frames_schema`); `protobuf_channels`: the channels a file carries in protobuf.
- `node_check`: `devtools/js/check-log.mjs` on a file: `@mcap/core`'s indexed reader reads its messages
  and Ajv (strict) validates them, those of a well-known Foxglove schema (`foxglove.SceneUpdate`,
  `foxglove.Log`) also against the official JSON schema of `@foxglove/schemas`; `official_schema`: that
  official schema. npm installs what they need into `devtools/js/node_modules` (from the lock file).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jsonschema
from mcap.records import Channel, Schema

from cranegw.log.encoding import decode_message
from cranegw.log.frameblock import frames_schema
from cranegw.log.reader import _records, log_files, read_raw_messages

JS_DIR = Path(__file__).resolve().parent / "js"
TYPES = ("boolean", "string", "number", "integer", "object", "array")
KEYWORDS = frozenset({
    "type", "properties", "items", "oneOf", "const", "contentEncoding",    # read by the viewers' parser
    "title", "description", "$comment", "$schema", "$id",                  # annotations
    "enum", "minimum", "maximum", "minItems", "maxItems", "required",      # validation our messages meet
})


def schema_problems(schema: dict[str, Any], where: str = "") -> list[str]:
    """Why Foxglove or Lichtblick would refuse this object schema (empty: they parse it)."""
    problems = [f"{where or '(root)'}: keyword {key!r} is not supported" for key in schema if key not in KEYWORDS]
    if schema.get("type") != "object":
        return [*problems, f"{where or '(root)'}: expected type 'object', got {schema.get('type')!r}"]
    properties = schema.get("properties")
    if not isinstance(properties, dict):
        return [*problems, f"{where or '(root)'}: an object needs 'properties' (an empty {{}} at least)"]
    for name, prop in properties.items():
        problems += _property_problems(prop, f"{where}.{name}" if where else name)
    return problems


def _property_problems(prop: dict[str, Any], where: str) -> list[str]:
    if "oneOf" in prop:
        unknown = [f"{where}: keyword {key!r} is not supported" for key in prop if key not in KEYWORDS]
        alternatives = prop["oneOf"]
        if not isinstance(alternatives, list) or not all(
                isinstance(a, dict) and isinstance(a.get("const"), (int, float)) and isinstance(a.get("title"), str)
                for a in alternatives):
            return [*unknown, f"{where}: oneOf alternatives must each have a title and a number const"]
        return unknown
    kind = prop.get("type")
    if kind not in TYPES:
        return [f"{where}: unsupported type {json.dumps(kind)} (one of {', '.join(TYPES)})"]
    if kind == "object":
        return schema_problems(prop, where)
    problems = [f"{where}: keyword {key!r} is not supported" for key in prop if key not in KEYWORDS]
    if kind == "string" and prop.get("contentEncoding", "base64") != "base64":
        problems.append(f"{where}: unsupported contentEncoding {prop['contentEncoding']!r}")
    if kind == "array":
        items = prop.get("items")
        if not isinstance(items, dict) or items.get("type") not in TYPES or items.get("type") == "array":
            problems.append(f"{where}: array items of unsupported type {json.dumps((items or {}).get('type'))}")
        elif items["type"] == "object":
            problems += schema_problems(items, f"{where}[]")
        elif items["type"] == "string" and "contentEncoding" in items:
            problems.append(f"{where}[]: a contentEncoding is not supported for array items")
        else:
            problems += [f"{where}[]: keyword {key!r} is not supported" for key in items if key not in KEYWORDS]
    return problems


def _channels(path: str | os.PathLike) -> Iterator[tuple[Channel, Schema]]:
    schemas: dict[int, Schema] = {}
    for record in _records(Path(path)):
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            yield record, schemas[record.schema_id]


def channel_schemas(path: str | os.PathLike) -> dict[str, dict[str, Any]]:
    """Topic → the JSON schema its channel has in this file (as a viewer sees it), of its JSON channels."""
    out: dict[str, dict[str, Any]] = {}
    for channel, schema in _channels(path):
        if channel.message_encoding == "json":
            assert schema.encoding == "jsonschema", channel.topic
            out[channel.topic] = json.loads(schema.data)
    return out


def protobuf_channels(path: str | os.PathLike) -> dict[str, Schema]:
    """Topic → the schema record (message name, FileDescriptorSet) of each protobuf channel of this file."""
    return {channel.topic: schema for channel, schema in _channels(path)
            if channel.message_encoding == "protobuf" and schema.encoding == "protobuf"}


def violations(paths_or_dir: Any) -> tuple[Counter, Counter, list[str]]:
    """(messages per topic, messages failing their schema per topic, the first few failures)."""
    validators = {}
    for path in log_files(paths_or_dir):
        for topic, schema in channel_schemas(path).items():
            jsonschema.Draft202012Validator.check_schema(schema)
            validators.setdefault(topic, jsonschema.Draft202012Validator(schema))
        for topic in protobuf_channels(path):     # a block of frames: the frames-channel messages it holds
            validators.setdefault(topic, jsonschema.Draft202012Validator(frames_schema(decoded=True)))
    seen: Counter = Counter()
    failed: Counter = Counter()
    examples: list[str] = []
    for topic, _, data in read_raw_messages(paths_or_dir):
        seen[topic] += 1
        error = jsonschema.exceptions.best_match(validators[topic].iter_errors(decode_message(data)))
        if error is not None:
            failed[topic] += 1
            if len(examples) < 5:
                examples.append(f"{topic}: {error.json_path}: {error.message}")
    return seen, failed, examples


def _node_ready() -> str:
    """node's path, once the npm packages of package.json are installed (npm ci when one is missing)."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        raise RuntimeError("node and npm are needed (Debian: apt-get install nodejs npm)")
    packages = json.loads((JS_DIR / "package.json").read_text())["dependencies"]
    if not all((JS_DIR / "node_modules" / name).is_dir() for name in packages):
        subprocess.run([npm, "ci", "--no-audit", "--no-fund", "--silent"], cwd=JS_DIR, check=True, timeout=600)
    return node


def _node(script: str, *args: str) -> Any:
    """A script of devtools/js run by node, its output read as JSON; installs the npm packages of
    package.json when one is missing."""
    out = subprocess.run([_node_ready(), str(JS_DIR / script), *args], capture_output=True, text=True, timeout=300)
    if out.returncode != 0:
        raise RuntimeError(f"{script} failed: {out.stderr.strip()}")
    return json.loads(out.stdout)


def node_check(path: str | os.PathLike) -> dict[str, Any]:
    """`check-log.mjs` on one MCAP file: per topic, messages read by `@mcap/core`'s indexed reader and
    messages Ajv refused (and of a well-known Foxglove schema, in `official`, those its official JSON schema
    refused); the file's statistics."""
    return _node("check-log.mjs", str(path))


def official_schema(name: str) -> dict[str, Any]:
    """The official JSON schema of a well-known Foxglove message (`foxglove.SceneUpdate`), from the npm package
    @foxglove/schemas at the version of devtools/js/package-lock.json."""
    return _node("foxglove-schema.mjs", name)


def node_opcua_client(endpoint: str, user: str, password: str, target_m: float,
                      pki_dir: str | os.PathLike) -> list[str]:
    """The command line of `opcua-client.mjs` (node-opcua: browse, read, subscribe, Enable, MoveTo) against
    `endpoint`, for a subprocess of the caller's own (it runs while the crane does)."""
    return [_node_ready(), str(JS_DIR / "opcua-client.mjs"), endpoint, user, password, repr(target_m), str(pki_dir)]
