"""The CAN-frame channel's schemas, and its encoding in the log: a protobuf block of columns per chunk.

`FRAMES_SCHEMA` (JSON) is what the frames channel's messages are to everyone who reads them: one message per
run of frames logged one after another (a tick's), each frame field for field ROS can_msgs/Frame. The live
view sends them as they are; the MCAP log stores the messages of one chunk as one protobuf message,
`cranegw.CanFrameBlock`, field by field in columns (struct of arrays): an indexed MCAP file pays 31 bytes of
message record and 16 uncompressed bytes of message index per message, and a column of like values (the
identifiers, the payloads, the small steps of the stamps) compresses far better than frame after frame. Every
value is kept (docs/LOGS.md): the readers give back each logged message with its own log time, publish time
and sequence number, frame for frame as it was logged. Foxglove and Lichtblick decode the block from the
descriptor the file carries (`descriptor_set`), with its declared types (an identifier uint32, times int64).
"""

from __future__ import annotations

import base64
from collections.abc import Iterator
from typing import Any, NamedTuple

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

FRAME_SCHEMA: dict[str, Any] = {
    "title": "cranegw.CanFrame",
    "description": "A raw CAN frame, field for field ROS can_msgs/Frame, plus the direction seen from the gateway "
                   "and the gateway's clock",
    "type": "object",
    "properties": {
        "header": {
            "type": "object",
            "properties": {
                "stamp": {
                    "type": "object",
                    "description": "bus timestamp (µs resolution): when the frame came off the bus (rx) or was "
                                   "handed to it (tx); crane time in lockstep",
                    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
                },
                "frame_id": {"type": "string", "description": "CAN interface (bus.channel), the same both ways"},
            },
        },
        "id": {"type": "integer", "minimum": 0, "description": "arbitration id (11 or 29 bit)"},
        "is_rtr": {"type": "boolean"},
        "is_extended": {"type": "boolean"},
        "is_error": {"type": "boolean"},
        "dlc": {"type": "integer", "minimum": 0, "maximum": 8},
        "data": {"type": "string", "contentEncoding": "base64",
                 "description": "payload bytes (uint8[8]), zero-padded to 8, base64"},
        "direction": {"type": "string", "enum": ["rx", "tx"]},
        "offset_ns": {"type": "integer", "description": "gateway clock when received (rx) or sent (tx), less the "
                                                       "message's publish time (that of its first frame), ns"},
    },
}

# a frame in the drive protocol's own words (`DriveProtocol.describe`): the frames of a protocol that gives one
# carry it as `decoded` (`frames_schema(decoded=True)`)
DECODED_SCHEMA: dict[str, Any] = {
    "title": "cranegw.DecodedFrame",
    "type": "object",
    "description": "the frame in the drive protocol's own words (CANopen: its service, node and objects)",
    "properties": {
        "service": {"type": "string", "description": "NMT, SYNC, TPDO1 … RPDO4, EMCY, heartbeat, SDO request, "
                                                     "SDO response"},
        "node": {"type": "integer", "description": "node ID (NMT: the node addressed, 0 all)"},
        "objects": {"type": "array", "description": "a PDO's mapped objects in order",
                    "items": {"title": "cranegw.PdoObject", "type": "object", "properties": {
                        "object": {"type": "string", "description": "index:subindex, hex"},
                        "name": {"type": "string"}, "value": {"type": "integer"}}}},
        "command": {"type": "string", "description": "NMT command; SDO command specifier"},
        "state": {"type": "string", "description": "heartbeat: the node's NMT state"},
        "object": {"type": "string", "description": "SDO: the object, index:subindex, hex"},
        "data": {"type": "integer", "description": "SDO: an expedited transfer's value (a COB-ID such as "
                                                   "0x80000182 among them)"},
        "abort_code": {"type": "integer", "description": "SDO abort code"},
        "error_code": {"type": "integer", "description": "EMCY error code"},
        "error_register": {"type": "integer", "description": "EMCY: the error register 0x1001"},
        "text": {"type": "string", "description": "the meaning of an error or abort code"},
    },
}

FRAMES_SCHEMA: dict[str, Any] = {
    "title": "cranegw.CanFrames",
    "description": "CAN frames received and sent one after another, with nothing else logged between them "
                   "(one tick's, as a rule), in the order the gateway saw them",
    "type": "object",
    "properties": {"frames": {"type": "array", "items": FRAME_SCHEMA}},
}


class FrameRows(NamedTuple):
    """A frames-channel message as the daemon's hook gathers it: one `frame_row` per frame, on interface
    `frame_id`. The log's writer makes it the `FRAMES_SCHEMA` message (`message()`), off the control loop: a
    tuple per frame is cheaper to gather and to hand over (pickled to a writer process) than its dict."""

    frame_id: str
    rows: list[tuple]

    def message(self) -> dict[str, Any]:
        """The frames-channel message (`FRAMES_SCHEMA`) of these frames."""
        return {"frames": [frame_of_row(row, self.frame_id) for row in self.rows]}


def frame_row(msg: Any, direction: str, offset_ns: int, stamp_s: float, decoded: dict[str, Any] | None = None
              ) -> tuple:
    """A python-can frame as a row of `FrameRows` (`frame_of_row` makes its `FRAME_SCHEMA` frame): its
    `direction` "rx"/"tx", gateway time as `offset_ns` from the message's publish time, bus stamp `stamp_s`
    and the protocol's reading `decoded`. A frame the channel cannot hold raises here, in the hook."""
    if direction not in _DIRECTIONS:
        raise ValueError(f"direction must be 'rx' or 'tx', not {direction!r}")
    if msg.is_fd or len(msg.data) > 8:
        raise ValueError("can_msgs/Frame holds classic CAN frames only (at most 8 data bytes)")
    return (direction, offset_ns, stamp_s, msg.arbitration_id, msg.is_remote_frame, msg.is_extended_id,
            msg.is_error_frame, msg.dlc, b"" if msg.is_remote_frame else bytes(msg.data), decoded)


def frame_of_row(row: tuple, frame_id: str) -> dict[str, Any]:
    """The `FRAME_SCHEMA` frame of a `frame_row` (the stamp kept to the microsecond: a float epoch
    timestamp holds no finer time)."""
    direction, offset_ns, stamp_s, ident, is_rtr, is_extended, is_error, dlc, payload, decoded = row
    stamp_ns = round(stamp_s * 1e6) * 1000
    frame = {
        "header": {"stamp": {"sec": stamp_ns // 1_000_000_000, "nsec": stamp_ns % 1_000_000_000},
                   "frame_id": frame_id},
        "id": ident,
        "is_rtr": is_rtr,
        "is_extended": is_extended,
        "is_error": is_error,
        "dlc": dlc,
        "data": base64.b64encode(payload.ljust(8, b"\0")).decode(),
        "direction": direction,
        "offset_ns": offset_ns,
    }
    if decoded is not None:
        frame["decoded"] = decoded
    return frame


def frames_schema(decoded: bool) -> dict[str, Any]:
    """The frames channel's schema; `decoded`: its frames carry the protocol's reading (`DECODED_SCHEMA`)."""
    if not decoded:
        return FRAMES_SCHEMA
    frame = {**FRAME_SCHEMA, "properties": {**FRAME_SCHEMA["properties"], "decoded": DECODED_SCHEMA}}
    return {**FRAMES_SCHEMA, "properties": {"frames": {"type": "array", "items": frame}}}


BLOCK_NAME = "cranegw.CanFrameBlock"
_FD = descriptor_pb2.FieldDescriptorProto
# the block's columns: (name, protobuf type, what each holds). Per logged message, then per frame. A `…_step`
# column holds each value less the one before it (the first: the value itself), which is what compresses.
MESSAGE_COLUMNS = (
    ("sequence_step", _FD.TYPE_SINT64, "the message's sequence number (the order of the daemon's hooks), as a step"),
    ("log_time_step_ns", _FD.TYPE_SINT64, "the message's log time, ns, as a step"),
    ("publish_time_step_ns", _FD.TYPE_SINT64, "the message's publish time (the gateway clock at its first "
                                              "frame), ns, as a step"),
    ("frame_count", _FD.TYPE_UINT32, "how many of the frames below are the message's"),
)
FRAME_COLUMNS = (
    ("stamp_step_ns", _FD.TYPE_SINT64, "header.stamp (bus timestamp, ns since the epoch) as a step"),
    ("offset_ns", _FD.TYPE_SINT64, FRAME_SCHEMA["properties"]["offset_ns"]["description"]),
    ("id", _FD.TYPE_UINT32, FRAME_SCHEMA["properties"]["id"]["description"]),
    ("dlc", _FD.TYPE_UINT32, "data length code"),
    ("is_rtr", _FD.TYPE_BOOL, "remote frame"),
    ("is_extended", _FD.TYPE_BOOL, "29-bit identifier"),
    ("is_error", _FD.TYPE_BOOL, "error frame"),
    ("direction", _FD.TYPE_ENUM, "rx: received by the gateway, tx: sent by it"),
    ("frame_id", _FD.TYPE_STRING, "header.frame_id: the CAN interface"),
    ("described", _FD.TYPE_BOOL, "the frame has a `decoded` below (the next one in order)"),
)
_DIRECTIONS = ("rx", "tx")     # FRAME_SCHEMA's enum, as the values of the Direction enum
_FRAME_KEYS = frozenset({*FRAME_SCHEMA["properties"], "decoded"})    # what the columns hold of a frame
PAYLOADS_DOC = (" the payloads, identifier by identifier in increasing order, each identifier's in byte planes:"
                " the first byte of each of its frames in order, then the second, …, every frame's payload (its DLC"
                " bytes, none for a remote frame) padded with zeros to the longest of its identifier's\n")


def _scalar(prop: dict[str, Any]) -> int:
    kind = prop["type"]
    if kind == "integer":
        return _FD.TYPE_INT64      # an SDO value or a COB-ID (0x80000182) needs more than int32
    return {"string": _FD.TYPE_STRING, "boolean": _FD.TYPE_BOOL, "number": _FD.TYPE_DOUBLE}[kind]


def _message_of(schema: dict[str, Any], name: str, into: Any, scope: str) -> None:
    """A protobuf message type of a JSON object schema (the decoded frame): its scalars optional (so that the
    keys present are known), an array of objects a repeated nested message."""
    message = into.add(name=name)
    for number, (key, prop) in enumerate(schema["properties"].items(), 1):
        field = message.field.add(name=key, number=number, json_name=key)
        if prop["type"] == "array":
            item = prop["items"]["title"].split(".")[-1]
            _message_of(prop["items"], item, message.nested_type, f"{scope}.{name}")
            field.label, field.type, field.type_name = _FD.LABEL_REPEATED, _FD.TYPE_MESSAGE, f"{scope}.{name}.{item}"
        else:
            field.label, field.type, field.proto3_optional = _FD.LABEL_OPTIONAL, _scalar(prop), True
            field.oneof_index = len(message.oneof_decl)
            message.oneof_decl.add(name=f"_{key}")


def _file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    file = descriptor_pb2.FileDescriptorProto(name="cranegw/can_frame_block.proto", package="cranegw",
                                              syntax="proto3")
    block = file.message_type.add(name=BLOCK_NAME.split(".")[-1])
    direction = block.enum_type.add(name="Direction")
    for value, name in enumerate(_DIRECTIONS):
        direction.value.add(name=name.upper(), number=value)
    for number, (name, kind, _doc) in enumerate((*MESSAGE_COLUMNS, *FRAME_COLUMNS), 1):
        field = block.field.add(name=name, number=number, label=_FD.LABEL_REPEATED, type=kind, json_name=name)
        if kind == _FD.TYPE_ENUM:
            field.type_name = ".cranegw.CanFrameBlock.Direction"
    number = len(MESSAGE_COLUMNS) + len(FRAME_COLUMNS)
    block.field.add(name="data", number=number + 1, label=_FD.LABEL_OPTIONAL, type=_FD.TYPE_BYTES, json_name="data")
    _message_of(DECODED_SCHEMA, "DecodedFrame", block.nested_type, f".{BLOCK_NAME}")
    block.field.add(name="decoded", number=number + 2, label=_FD.LABEL_REPEATED, type=_FD.TYPE_MESSAGE,
                    type_name=".cranegw.CanFrameBlock.DecodedFrame", json_name="decoded")
    # the descriptions, for whoever reads the schema (protobuf keeps them as source comments)
    info = file.source_code_info.location
    for number, (_name, _kind, doc) in enumerate((*MESSAGE_COLUMNS, *FRAME_COLUMNS), 1):
        info.add(path=[4, 0, 2, number - 1], leading_comments=f" {doc}\n")
    info.add(path=[4, 0, 2, number], leading_comments=PAYLOADS_DOC)
    info.add(path=[4, 0, 2, number + 1], leading_comments=" the protocol's reading of each described frame\n")
    return file


def descriptor_set() -> bytes:
    """The block's schema as MCAP wants a protobuf schema: a serialised FileDescriptorSet."""
    return descriptor_pb2.FileDescriptorSet(file=[_file_descriptor()]).SerializeToString()


_CLASSES: dict[bytes, Any] = {}


def block_class(schema_data: bytes) -> Any:
    """The message class of a block from the descriptor a file carries (so a file is read by its own schema)."""
    cls = _CLASSES.get(schema_data)
    if cls is None:
        pool = descriptor_pool.DescriptorPool()
        for file in descriptor_pb2.FileDescriptorSet.FromString(schema_data).file:
            pool.Add(file)
        cls = _CLASSES[schema_data] = message_factory.GetMessageClass(pool.FindMessageTypeByName(BLOCK_NAME))
    return cls


def _fill(message: Any, value: dict[str, Any]) -> None:
    for key, item in value.items():
        if isinstance(item, list):
            for element in item:
                _fill(getattr(message, key).add(), element)
        else:
            setattr(message, key, item)


def _as_dict(message: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for field, value in message.ListFields():
        out[field.name] = [_as_dict(v) for v in value] if field.is_repeated else value
    return out


class FrameBlock:
    """The frames-channel messages of the chunk being filled, column by column; `take()` encodes them."""

    def __init__(self, schema_data: bytes):
        self._class = block_class(schema_data)
        self._decoded_class = message_factory.GetMessageClass(
            self._class.DESCRIPTOR.nested_types_by_name["DecodedFrame"])
        self._clear()

    def _clear(self) -> None:
        self._columns: dict[str, list] = {name: [] for name, *_ in (*MESSAGE_COLUMNS, *FRAME_COLUMNS)}
        self._payloads: list[bytes] = []
        self._decoded: list[Any] = []          # DecodedFrame messages
        self._last = [0, 0, 0]              # sequence, log time, publish time of the message before
        self._last_stamp = 0
        self.first_log_ns = self.last_log_ns = self.first_publish_ns = self.first_sequence = 0
        self.count = 0
        self.pending_bytes = 0              # about the bytes added (before zstd): for the chunk's size

    def add(self, log_time_ns: int, publish_time_ns: int | None, sequence: int, message: dict[str, Any]) -> None:
        """One frames-channel message (`FRAMES_SCHEMA`). A frame that does not fit the block raises before
        anything is added (the block stays whole)."""
        publish = log_time_ns if publish_time_ns is None else publish_time_ns
        rows, payloads, decoded = [], [], []
        stamp_before = self._last_stamp
        for frame in message["frames"]:
            stamp = frame["header"]["stamp"]
            stamp_ns = stamp["sec"] * 1_000_000_000 + stamp["nsec"]
            if not frame.keys() <= _FRAME_KEYS:
                raise ValueError(f"frame {frame['id']:#x}: {', '.join(sorted(frame.keys() - _FRAME_KEYS))} not a "
                                 "field of the frames block")
            payload = base64.b64decode(frame["data"])
            if payload != _padded(payload[:frame["dlc"]], frame["is_rtr"], frame["dlc"]):
                raise ValueError(f"frame {frame['id']:#x}: data {frame['data']!r} is not its dlc bytes, zero-padded")
            reading = frame.get("decoded")
            if reading is not None:
                decoded.append(self._decoded_class())
                _fill(decoded[-1], reading)
            rows.append((stamp_ns - stamp_before, frame["offset_ns"], frame["id"], frame["dlc"], frame["is_rtr"],
                         frame["is_extended"], frame["is_error"], _DIRECTIONS.index(frame["direction"]),
                         frame["header"]["frame_id"], reading is not None))
            payloads.append(b"" if frame["is_rtr"] else payload[:frame["dlc"]])
            stamp_before = stamp_ns
        c = self._columns
        if rows:
            for (name, *_), column in zip(FRAME_COLUMNS, zip(*rows, strict=True), strict=True):
                c[name] += column
        self._payloads += payloads
        self._decoded += decoded
        self._last_stamp = stamp_before
        if self.count == 0:
            self.first_log_ns = self.last_log_ns = log_time_ns
            self.first_publish_ns, self.first_sequence = publish, sequence
        self.first_log_ns = min(self.first_log_ns, log_time_ns)    # the wall clock may step back
        self.last_log_ns = max(self.last_log_ns, log_time_ns)
        last = self._last
        c["sequence_step"].append(sequence - last[0])
        c["log_time_step_ns"].append(log_time_ns - last[1])
        c["publish_time_step_ns"].append(publish - last[2])
        c["frame_count"].append(len(rows))
        self._last = [sequence, log_time_ns, publish]
        self.count += 1
        self.pending_bytes += 24 + 24 * len(rows)

    def take(self) -> bytes:
        """The block of the messages added since the last `take` (then empty)."""
        block = self._class(data=_planes(self._columns["id"], self._payloads), **self._columns)
        block.decoded.extend(self._decoded)
        self._clear()
        return block.SerializeToString()


def _planes(ids: list[int], payloads: list[bytes]) -> bytes:
    """`PAYLOADS_DOC`: the bytes of one signal lie side by side, which is what compresses (half the block)."""
    by_id: dict[int, list[bytes]] = {}
    for ident, payload in zip(ids, payloads, strict=True):
        by_id.setdefault(ident, []).append(payload)
    out = bytearray()
    for ident in sorted(by_id):
        rows = by_id[ident]
        width = max(map(len, rows))
        joined = b"".join(row.ljust(width, b"\0") for row in rows)
        for byte in range(width):
            out += joined[byte::width]
    return bytes(out)


def _payloads(ids: Any, sizes: list[int], data: bytes) -> list[bytes]:
    """Each frame's payload (its `sizes` bytes) from `_planes`' bytes."""
    order: dict[int, list[int]] = {}
    for frame, ident in enumerate(ids):
        order.setdefault(ident, []).append(frame)
    out: list[bytes] = [b""] * len(sizes)
    at = 0
    for ident in sorted(order):
        frames = order[ident]
        count, width = len(frames), max(sizes[f] for f in frames)
        rows = bytearray(count * width)
        for byte in range(width):
            rows[byte::width] = data[at + byte * count:at + (byte + 1) * count]
        at += count * width
        for row, frame in enumerate(frames):
            out[frame] = bytes(rows[row * width:row * width + sizes[frame]])
    if at != len(data):
        raise ValueError(f"a frame block's payloads are {len(data)} bytes, its frames' {at}")
    return out


def _padded(payload: bytes, is_rtr: bool, dlc: int) -> bytes:
    return (b"" if is_rtr else payload[:dlc]).ljust(8, b"\0")


def block_frame_count(cls: Any, data: bytes) -> int:
    """How many frames a block holds."""
    return len(cls.FromString(data).id)


def block_messages(cls: Any, data: bytes) -> Iterator[tuple[int, int, int, dict[str, Any]]]:
    """(sequence, log time ns, publish time ns, message) of each frames-channel message of a block, as logged."""
    block = cls.FromString(data)
    if not sum(block.frame_count) == len(block.id) == len(block.dlc) == len(block.described) or \
            sum(block.described) != len(block.decoded):
        raise ValueError("a frame block whose columns do not run in step")
    decoded = iter(block.decoded)
    sequence = log_time = publish = stamp = 0
    frame = 0
    stamp_steps, offsets, ids, dlcs = block.stamp_step_ns, block.offset_ns, block.id, block.dlc
    rtrs, extended, errors, directions = block.is_rtr, block.is_extended, block.is_error, block.direction
    frame_ids, described = block.frame_id, block.described
    payloads = _payloads(ids, [0 if rtr else dlc for rtr, dlc in zip(rtrs, dlcs, strict=True)], block.data)
    for i, count in enumerate(block.frame_count):
        sequence += block.sequence_step[i]
        log_time += block.log_time_step_ns[i]
        publish += block.publish_time_step_ns[i]
        frames = []
        for j in range(frame, frame + count):
            stamp += stamp_steps[j]
            out = {"header": {"stamp": {"sec": stamp // 1_000_000_000, "nsec": stamp % 1_000_000_000},
                              "frame_id": frame_ids[j]},
                   "id": ids[j], "is_rtr": rtrs[j], "is_extended": extended[j], "is_error": errors[j],
                   "dlc": dlcs[j], "data": base64.b64encode(payloads[j].ljust(8, b"\0")).decode(),
                   "direction": _DIRECTIONS[directions[j]], "offset_ns": offsets[j]}
            if described[j]:
                out["decoded"] = _as_dict(next(decoded))
            frames.append(out)
        frame += count
        yield sequence, log_time, publish, {"frames": frames}
