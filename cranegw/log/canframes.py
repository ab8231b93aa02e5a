"""The CAN-frame channel of the logs, its conversions, and the python-can log-format plugins.

Every frame the gateway received or sent is a message on `FRAMES_TOPIC`: the fields of ROS can_msgs/Frame
plus the direction seen from the gateway. `can.LogReader("x.mcap")`, `can.Logger("x.mcap")` and
`python -m can.player x.mcap` work on these frames through the `can.io.message_reader` /
`can.io.message_writer` entry points (see pyproject.toml); `export_candump` writes can-utils' format.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from typing import Any, TextIO

import can
from can.io.generic import MessageReader, SizedMessageWriter

from cranegw.log.encoding import encode_message
from cranegw.log.mcapfile import CHUNK_BYTES, McapFile
from cranegw.log.metadata import software_versions
from cranegw.log.reader import PathsOrDir, read_messages

FRAMES_TOPIC = "/can/frames"
CAN_ERR_FLAG = 0x20000000

FRAME_SCHEMA: dict[str, Any] = {
    "title": "cranegw.CanFrame",
    "description": "A raw CAN frame, field for field ROS can_msgs/Frame, plus the direction seen from the gateway",
    "type": "object",
    "properties": {
        "header": {
            "type": "object",
            "properties": {
                "stamp": {
                    "type": "object",
                    "description": "bus timestamp (µs resolution)",
                    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
                },
                "frame_id": {"type": "string", "description": "CAN channel (interface) name"},
            },
        },
        "id": {"type": "integer", "minimum": 0, "description": "arbitration id (11 or 29 bit)"},
        "is_rtr": {"type": "boolean"},
        "is_extended": {"type": "boolean"},
        "is_error": {"type": "boolean"},
        "dlc": {"type": "integer", "minimum": 0, "maximum": 8},
        "data": {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 255},
                 "minItems": 8, "maxItems": 8, "description": "payload, zero-padded to 8 bytes"},
        "direction": {"type": "string", "enum": ["rx", "tx"]},
        "decoded": {"type": "object", "description": "the frame in the drive protocol's own words (CANopen: "
                    "service, node, objects and their values); absent where the protocol adds nothing"},
    },
}


def frame_message(msg: can.Message, direction: str) -> dict:
    """The frames-channel message (ROS can_msgs/Frame fields + direction "rx"/"tx") of a python-can frame.

    The bus timestamp is kept to the microsecond: a float epoch timestamp holds no finer time.
    """
    if direction not in ("rx", "tx"):
        raise ValueError(f"direction must be 'rx' or 'tx', not {direction!r}")
    if msg.is_fd or len(msg.data) > 8:
        raise ValueError("can_msgs/Frame holds classic CAN frames only (at most 8 data bytes)")
    stamp_ns = round(msg.timestamp * 1e6) * 1000
    payload = b"" if msg.is_remote_frame else bytes(msg.data)
    return {
        "header": {"stamp": {"sec": stamp_ns // 1_000_000_000, "nsec": stamp_ns % 1_000_000_000},
                   "frame_id": "" if msg.channel is None else str(msg.channel)},
        "id": msg.arbitration_id,
        "is_rtr": msg.is_remote_frame,
        "is_extended": msg.is_extended_id,
        "is_error": msg.is_error_frame,
        "dlc": msg.dlc,
        "data": list(payload.ljust(8, b"\0")),
        "direction": direction,
    }


def frame_stamp_ns(frame: dict) -> int:
    """The bus timestamp of a frames-channel message, ns since the epoch."""
    stamp = frame["header"]["stamp"]
    return stamp["sec"] * 1_000_000_000 + stamp["nsec"]


def can_message(frame: dict) -> can.Message:
    """The python-can frame of a frames-channel message (inverse of `frame_message`)."""
    dlc = frame["dlc"]
    return can.Message(
        timestamp=frame_stamp_ns(frame) / 1e9,
        arbitration_id=frame["id"],
        is_extended_id=frame["is_extended"],
        is_remote_frame=frame["is_rtr"],
        is_error_frame=frame["is_error"],
        dlc=dlc,
        data=b"" if frame["is_rtr"] else bytes(frame["data"][:dlc]),
        channel=frame["header"]["frame_id"] or None,
        is_rx=frame.get("direction", "rx") == "rx",
    )


def candump_line(frame: dict) -> str:
    """One line of can-utils `candump -l` format: `(1699999999.123456) can0 123#DEADBEEF`."""
    stamp = frame["header"]["stamp"]
    channel = frame["header"]["frame_id"] or "can0"
    if frame["is_error"]:
        ident = f"{CAN_ERR_FLAG | frame['id']:08X}"
    elif frame["is_extended"]:
        ident = f"{frame['id']:08X}"
    else:
        ident = f"{frame['id']:03X}"
    dlc = frame["dlc"]
    rtr = "R" + (f"{dlc:X}" if dlc else "")  # can-utils prints a remote frame's non-zero DLC after R
    payload = rtr if frame["is_rtr"] else bytes(frame["data"][:dlc]).hex().upper()
    return f"({stamp['sec']}.{stamp['nsec'] // 1000:06d}) {channel} {ident}#{payload}"


def export_candump(paths_or_dir: PathsOrDir, out: TextIO, start_ns: int | None = None,
                   end_ns: int | None = None) -> int:
    """Write the logged frames as `candump -l` lines to `out`; returns the number of frames written."""
    count = 0
    for _, _, frame in read_messages(paths_or_dir, topics=[FRAMES_TOPIC], start_ns=start_ns, end_ns=end_ns):
        out.write(candump_line(frame) + "\n")
        count += 1
    return count


class McapCanReader(MessageReader):
    """`can.LogReader("x.mcap")`: the frames channel of a cranegw MCAP file (or log directory)."""

    def __init__(self, file: str | os.PathLike, **kwargs: Any) -> None:
        self._paths = file

    def __iter__(self) -> Iterator[can.Message]:
        for _, _, frame in read_messages(self._paths, topics=[FRAMES_TOPIC]):
            yield can_message(frame)

    def stop(self) -> None:
        """Nothing to release: files are opened per iteration."""


class McapCanWriter(SizedMessageWriter):
    """`can.Logger("x.mcap")`: writes received frames to our frames channel (one file, no rotation).

    A frame's log time is its bus timestamp; chunks are closed every second of log time or 1 MB.
    """

    def __init__(self, file: str | os.PathLike, channel: str = "can0", **kwargs: Any) -> None:
        self._stream = open(file, "wb")  # noqa: SIM115 (closed in stop)
        self._file = McapFile(self._stream)
        self._file.start(f"cranegw/{software_versions()['cranegw']}")
        self._file.add_metadata("cranegw.version", software_versions())
        self._channel_id = self._file.add_channel(FRAMES_TOPIC, FRAME_SCHEMA)
        self._default_channel = channel
        self._chunk_start_ns: int | None = None

    def on_message_received(self, msg: can.Message) -> None:
        if msg.channel is None:
            msg = can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                              is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                              is_error_frame=msg.is_error_frame, dlc=msg.dlc, data=msg.data,
                              channel=self._default_channel, is_rx=msg.is_rx, check=False)
        frame = frame_message(msg, "rx" if msg.is_rx else "tx")
        log_time = frame_stamp_ns(frame)
        if self._chunk_start_ns is None:
            self._chunk_start_ns = log_time
        self._file.add_message(self._channel_id, log_time, encode_message({}, frame), group=msg.arbitration_id)
        if log_time - self._chunk_start_ns >= 1_000_000_000 or self._file.pending_bytes >= CHUNK_BYTES:
            self._file.flush_chunk()
            self._chunk_start_ns = None

    def file_size(self) -> int:
        return self._file.bytes_written + self._file.pending_bytes

    def stop(self) -> None:
        if not self._stream.closed:
            self._file.finish()
            self._stream.close()
