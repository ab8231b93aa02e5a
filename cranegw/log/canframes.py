"""The CAN-frame channel of the logs, its conversions, and the python-can log-format plugins.

Every frame the gateway received or sent is on `FRAMES_TOPIC`: the fields of ROS can_msgs/Frame plus the
direction seen from the gateway and the gateway's clock. Frames logged one after another go in one
message (`FRAMES_SCHEMA`: one tick's frames, as a rule); the daemon's log stores a chunk's messages as one
protobuf block (`cranegw.log.frameblock`), which the readers give back message by message.
`can.LogReader("x.mcap")`, `can.Logger("x.mcap")` and
`python -m can.player x.mcap` work on these frames through the `can.io.message_reader` /
`can.io.message_writer` entry points (see pyproject.toml); `export_candump` writes can-utils' format.
"""

from __future__ import annotations

import base64
import heapq
import os
from collections.abc import Iterator
from typing import Any, TextIO

import can
from can.io.generic import MessageReader, SizedMessageWriter

from cranegw.log.encoding import encode_message
from cranegw.log.frameblock import FRAMES_SCHEMA, frame_of_row, frame_row
from cranegw.log.integrity import LogHealth
from cranegw.log.mcapfile import CHUNK_BYTES, McapFile
from cranegw.log.metadata import software_versions
from cranegw.log.reader import PathsOrDir, read_messages, warn_damage

FRAMES_TOPIC = "/can/frames"
FRAME_MARK = b'"direction":'  # once in every frame's JSON (a key, never inside a string value): counts frames
CAN_ERR_FLAG = 0x20000000
# how far out of bus-time order the frames of a log may be (a frame that arrived while a tick computed is
# logged with the next tick's): the candump export puts them back in order within this window
EXPORT_REORDER_NS = 1_000_000_000

def frame_message(msg: can.Message, direction: str, offset_ns: int = 0, frame_id: str | None = None,
                  stamp_s: float | None = None) -> dict:
    """One frame of a frames-channel message (ROS can_msgs/Frame fields + direction "rx"/"tx" + its gateway
    time as an offset from the message's publish time) of a python-can frame; `frame_id` (default: the
    frame's channel) names the interface and `stamp_s` (default: its timestamp) is the bus stamp.

    The stamp is kept to the microsecond: a float epoch timestamp holds no finer time.
    """
    row = frame_row(msg, direction, offset_ns, msg.timestamp if stamp_s is None else stamp_s)
    if frame_id is None:
        frame_id = "" if msg.channel is None else str(msg.channel)
    return frame_of_row(row, frame_id)


def frames_of(message: dict, publish_time_ns: int) -> list[tuple[int, dict]]:
    """(gateway time ns, frame) of each frame of a frames-channel message; a log written before frames were
    batched has one frame per message, at the message's publish time."""
    if "frames" in message:
        return [(publish_time_ns + frame["offset_ns"], frame) for frame in message["frames"]]
    return [(publish_time_ns, message)]


def frame_payload(frame: dict) -> bytes:
    """The `dlc` payload bytes of a frame (base64; a list of byte values in logs before base64)."""
    data = frame["data"]
    raw = base64.b64decode(data) if isinstance(data, str) else bytes(data)
    return raw[:frame["dlc"]]


def frame_stamp_ns(frame: dict) -> int:
    """The bus timestamp of a frame, ns since the epoch (crane time in lockstep)."""
    stamp = frame["header"]["stamp"]
    return stamp["sec"] * 1_000_000_000 + stamp["nsec"]


def can_message(frame: dict) -> can.Message:
    """The python-can frame of a frame (inverse of `frame_message`)."""
    return can.Message(
        timestamp=frame_stamp_ns(frame) / 1e9,
        arbitration_id=frame["id"],
        is_extended_id=frame["is_extended"],
        is_remote_frame=frame["is_rtr"],
        is_error_frame=frame["is_error"],
        dlc=frame["dlc"],
        data=b"" if frame["is_rtr"] else frame_payload(frame),
        channel=frame["header"]["frame_id"] or None,
        is_rx=frame.get("direction", "rx") == "rx",
    )


def logged_frames(paths_or_dir: PathsOrDir, start_ns: int | None = None,
                  end_ns: int | None = None, health: LogHealth | None = None) -> Iterator[dict]:
    """The frames of a log, message after message (log-time order), each message's in the order logged; a
    damaged chunk's are skipped (reported into `health`, or logged as warnings)."""
    for _, log_time, message in read_messages(paths_or_dir, topics=[FRAMES_TOPIC], start_ns=start_ns,
                                              end_ns=end_ns, health=health):
        for _, frame in frames_of(message, log_time):
            yield frame


def candump_line(frame: dict, default_channel: str = "can0") -> str:
    """One line of can-utils `candump -l` format with python-can's direction mark:
    `(1699999999.123456) can0 123#DEADBEEF R` (T: sent by the gateway; error frames have no mark)."""
    stamp = frame["header"]["stamp"]
    channel = frame["header"]["frame_id"] or default_channel
    if frame["is_error"]:
        ident = f"{CAN_ERR_FLAG | frame['id']:08X}"
    elif frame["is_extended"]:
        ident = f"{frame['id']:08X}"
    else:
        ident = f"{frame['id']:03X}"
    dlc = frame["dlc"]
    rtr = "R" + (f"{dlc:X}" if dlc else "")  # can-utils prints a remote frame's non-zero DLC after R
    payload = rtr if frame["is_rtr"] else frame_payload(frame).hex().upper()
    mark = "" if frame["is_error"] else (" T" if frame.get("direction") == "tx" else " R")
    return f"({stamp['sec']}.{stamp['nsec'] // 1000:06d}) {channel} {ident}#{payload}{mark}"


def export_candump(paths_or_dir: PathsOrDir, out: TextIO, start_ns: int | None = None,
                   end_ns: int | None = None, health: LogHealth | None = None) -> int:
    """Write the logged frames as `candump -l` lines to `out`, in bus-time order; returns the number written.

    A frame that arrived while a tick computed is logged after that tick's sent frames, though stamped
    before them: frames are put back in stamp order within `EXPORT_REORDER_NS`.
    """
    held: list[tuple[int, int, dict]] = []
    count = 0
    for order, frame in enumerate(logged_frames(paths_or_dir, start_ns, end_ns, health)):
        stamp = frame_stamp_ns(frame)
        heapq.heappush(held, (stamp, order, frame))
        while held[0][0] < stamp - EXPORT_REORDER_NS:
            out.write(candump_line(heapq.heappop(held)[2]) + "\n")
            count += 1
    while held:
        out.write(candump_line(heapq.heappop(held)[2]) + "\n")
        count += 1
    return count


class McapCanReader(MessageReader):
    """`can.LogReader("x.mcap")`: the frames channel of a cranegw MCAP file (or log directory). A damaged chunk's
    frames are skipped, every intact chunk's read; what was lost is logged as a warning and is `health`."""

    def __init__(self, file: str | os.PathLike, **kwargs: Any) -> None:
        self._paths = file
        self.health = LogHealth()

    def __iter__(self) -> Iterator[can.Message]:
        self.health = LogHealth()
        for frame in logged_frames(self._paths, health=self.health):
            yield can_message(frame)
        warn_damage(self.health)

    def stop(self) -> None:
        """Nothing to release: files are opened per iteration."""


class McapCanWriter(SizedMessageWriter):
    """`can.Logger("x.mcap")`: writes received frames to our frames channel (one file, no rotation).

    One frame per message (python-can hands them over one at a time), its log time its bus timestamp
    (there is no gateway clock); chunks are closed every second of log time or 1 MB.
    """

    def __init__(self, file: str | os.PathLike, channel: str = "can0", **kwargs: Any) -> None:
        self._stream = open(file, "wb")  # noqa: SIM115 (closed in stop)
        self._file = McapFile(self._stream)
        self._file.start(f"cranegw/{software_versions()['cranegw']}")
        self._file.add_metadata("cranegw.version", software_versions())
        self._channel_id = self._file.add_channel(FRAMES_TOPIC, FRAMES_SCHEMA)
        self._default_channel = channel
        self._chunk_start_ns: int | None = None

    def on_message_received(self, msg: can.Message) -> None:
        frame_id = self._default_channel if msg.channel is None else str(msg.channel)
        frame = frame_message(msg, "rx" if msg.is_rx else "tx", 0, frame_id)
        log_time = frame_stamp_ns(frame)
        if self._chunk_start_ns is None:
            self._chunk_start_ns = log_time
        self._file.add_message(self._channel_id, log_time, encode_message({}, {"frames": [frame]}),
                               group=msg.arbitration_id)
        if log_time - self._chunk_start_ns >= 1_000_000_000 or self._file.pending_bytes >= CHUNK_BYTES:
            self._file.flush_chunk()
            self._chunk_start_ns = None

    def file_size(self) -> int:
        return self._file.bytes_written + self._file.pending_bytes

    def stop(self) -> None:
        if not self._stream.closed:
            self._file.finish()
            self._stream.close()
