"""The README's generated reference sections: the config schema, the CAN frames and the exit codes, from
their sources.

    python -m devtools.reference_docs --write README.md     (rewrite the marked sections)
    python -m devtools.reference_docs --check README.md     (exit 1 when they are stale; a test runs it)

Sections are delimited by `<!-- BEGIN name -->` and `<!-- END name -->` lines.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
from pathlib import Path

import cantools

from cranegw.cli import exitcodes
from cranegw.config import DEFAULT_DBC, Config
from cranegw.protocol.dbc.codec import FrameCodec
from cranegw.protocol.dbc.layout import format_number, signal_range


def _default(value: object) -> str:
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str) and value.startswith(str(DEFAULT_DBC.parent)):
        return f"built-in `{Path(value).name}`"
    if value == {}:
        return "{} (built-in)"
    if value == "":
        return "empty"
    if value == ():
        return "[] (empty)"
    return f"`{value}`"


def _bound(meta: dict) -> str:
    if meta.get("choices"):
        return " / ".join(meta["choices"])
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is None and hi is None:
        return ""
    left = "" if lo is None else f"{'>' if meta.get('lo_open') else '≥'} {lo:g}"
    right = "" if hi is None else f"≤ {hi:g}"
    return ", ".join(p for p in (left, right) if p)


def config_reference() -> str:
    lines = ["| key | unit | default | bound | meaning |", "|---|---|---|---|---|"]

    def walk(obj: object, prefix: str) -> None:
        for f in dataclasses.fields(obj):
            if f.metadata.get("internal"):
                continue
            value = getattr(obj, f.name)
            key = f"{prefix}{f.name}"
            if dataclasses.is_dataclass(value):
                walk(value, key + ".")
                continue
            meta = f.metadata
            if meta.get("entries") is not None:
                doc = meta.get("doc", "").replace("|", "\\|")
                lines.append(f"| `{key}` |  | {{}} | {' / '.join(meta['choices'])} | {doc} |")
                walk(meta["entries"](), f"{key}.<axis>.")
                continue
            if meta.get("items") is not None:
                doc = meta.get("doc", "").replace("|", "\\|")
                lines.append(f"| `{key}` |  | {_default(value)} |  | {doc} |")
                walk(meta["items"](), f"{key}[].")
                continue
            doc = meta.get("doc", "").replace("|", "\\|")
            lines.append(f"| `{key}` | {meta.get('unit', '')} | {_default(value)} | {_bound(meta)} | {doc} |")

    walk(Config(), "")
    return "\n".join(lines) + "\n"


def mapping_markdown(codec: FrameCodec) -> str:
    """The role mapping as a markdown table (role, message, id, data ID, quantity → signal)."""
    lines = ["| Role | Message | ID | Data ID | Quantities → signals |", "|---|---|---|---|---|"]
    for lay in codec.layouts():
        pairs = [(f.quantity, f.signal) for f in lay.fields]
        pairs += [(q, s) for q, s in (("counter", lay.counter_signal), ("crc", lay.crc_signal)) if s]
        q = ", ".join(f"{quantity} → {signal}" for quantity, signal in pairs)
        did = f"0x{lay.data_id:04X}" if lay.data_id is not None else "–"
        lines.append(f"| {lay.role} | {lay.message.name} | 0x{lay.message.frame_id:03X} | {did} | {q} |")
    return "\n".join(lines) + "\n"


def dbc_markdown(dbc: str | Path = DEFAULT_DBC) -> str:
    """The CAN frame reference, straight from the DBC: per message its identifier, length, period,
    sender and comment, and per signal its bits, scale, unit, range and comment."""
    db = cantools.database.load_file(str(dbc), database_format="dbc", strict=True)
    attrs = db.dbc.attributes if db.dbc is not None else {}
    baud = attrs["Baudrate"].value if "Baudrate" in attrs else None
    out = [f"Frames defined by `{Path(dbc).name}`: classical CAN, 11-bit identifiers"
           + (f", {baud // 1000} kbit/s" if baud else "") + ". Byte order: Intel (little-endian) unless "
           "marked Motorola; bits are numbered from bit 0 of byte 0.\n"]
    for m in sorted(db.messages, key=lambda m: m.frame_id):
        period = f"every {m.cycle_time} ms" if m.cycle_time else "event"
        size = f"{m.length} byte" + ("s" if m.length != 1 else "")
        out.append(f"### {m.name} — 0x{m.frame_id:03X}, {size}, {period}, "
                   f"from {', '.join(m.senders) or '–'}\n")
        if m.comment:
            out.append(f"{m.comment}\n")
        out.append("| Signal | Bits (start, length) | Type | Scale | Offset | Unit | Range | Meaning |")
        out.append("|---|---|---|---|---|---|---|---|")
        for s in sorted(m.signals, key=lambda s: s.start):
            order = "" if s.byte_order == "little_endian" else ", Motorola"
            kind = ("float" if s.is_float else ("signed" if s.is_signed else "unsigned")) + order
            lo, hi = signal_range(s)
            meaning = (s.comment or "").replace("|", "/")
            if s.choices:
                named = sorted(s.choices.items())
                meaning += " Values: " + ", ".join(f"{int(v)} = {n}" for v, n in named) + "."
            out.append(f"| {s.name} | {s.start}, {s.length} | {kind} | {format_number(s.scale)} | "
                       f"{format_number(s.offset)} | {s.unit or ''} | {format_number(lo)} … {format_number(hi)} | "
                       f"{meaning.strip()} |")
        out.append("")
    return "\n".join(out)


def frame_reference() -> str:
    return dbc_markdown(DEFAULT_DBC) + "\nRole mapping (built-in):\n\n" + mapping_markdown(FrameCodec())


SECTIONS = {"config-reference": config_reference, "frame-reference": frame_reference,
            "exit-codes": exitcodes.markdown}


def render(text: str) -> str:
    for name, make in SECTIONS.items():
        pattern = re.compile(rf"(<!-- BEGIN {name} -->\n).*?(<!-- END {name} -->)", re.S)
        if not pattern.search(text):
            raise ValueError(f"section markers for {name!r} are missing")
        body = make()
        text = pattern.sub(lambda m, body=body: m.group(1) + body + m.group(2), text)
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--write", metavar="FILE")
    group.add_argument("--check", metavar="FILE")
    args = parser.parse_args(argv)
    path = Path(args.write or args.check)
    text = path.read_text(encoding="utf-8")
    new = render(text)
    if args.write:
        path.write_text(new, encoding="utf-8")
        return 0
    if new != text:
        print(f"{path}: generated sections are stale; run python -m devtools.reference_docs --write {path}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
