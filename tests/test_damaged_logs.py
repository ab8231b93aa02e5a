"""A damaged log: replay reads every intact chunk, says what was lost, and exits DAMAGED_LOG.

One small demo log is made per module; its layout (chunks, their ticks, the summary) is read with mcap's own
reader, and bytes are flipped across the whole file: in every chunk, the header, the metadata, the message
indexes, the summary and the footer.
"""

import asyncio
import json
import logging
import subprocess
import sys
from pathlib import Path

import can
import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, DataEnd, Metadata
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

from cranegw.analysis import replay
from cranegw.cli.demo import run_demo
from cranegw.cli.exitcodes import ExitCode
from cranegw.cli.main import main as cli_main
from cranegw.config import Config
from cranegw.log.daemonlog import TICK_TOPIC
from cranegw.log.encoding import encode_message
from cranegw.log.frameblock import FRAMES_SCHEMA, block_class, block_messages
from cranegw.log.mcapfile import McapFile
from cranegw.log.reader import log_files

CRANEGW = Path(sys.executable).parent / "cranegw"
SWEEP_OFFSETS = 60
CHUNK_MESSAGES = 250


class Layout:
    """A demo log's layout by mcap's own reader: each chunk's byte range and tick numbers, the summary."""

    def __init__(self, path: Path):
        self.path = path
        self.data = path.read_bytes()
        with open(path, "rb") as stream:
            reader = make_reader(stream)
            summary = reader.get_summary()
            topics = {channel.id: channel.topic for channel in summary.channels.values()}
            self.chunks = []            # (start, end, start_ns, end_ns, tick numbers)
            for index in sorted(summary.chunk_indexes, key=lambda i: i.chunk_start_offset):
                stream.seek(index.chunk_start_offset + 9)
                chunk = Chunk.read(ReadDataStream(stream))
                ticks = {json.loads(r.data)["tick"] for r in breakup_chunk(chunk, validate_crc=True)
                         if getattr(r, "channel_id", None) in topics and topics[r.channel_id] == TICK_TOPIC}
                self.chunks.append((index.chunk_start_offset, index.chunk_start_offset + index.chunk_length,
                                    index.message_start_time, index.message_end_time, ticks))
        self.ticks = set().union(*(c[4] for c in self.chunks))

    def chunk_at(self, offset: int) -> int | None:
        return next((k for k, c in enumerate(self.chunks) if c[0] <= offset < c[1]), None)

    def flipped(self, offset: int, target: Path, mask: int = 0x20) -> Path:
        data = bytearray(self.data)
        data[offset] ^= mask
        target.write_bytes(bytes(data))
        return target


def rewrite(source: Path, target: Path, keep=lambda log_time_ns: True, every: int = CHUNK_MESSAGES,
            json_frames: bool = False) -> Path:
    """`source`'s metadata, channels and the messages whose log time `keep` takes, by our writer, a chunk every
    `every` messages (the daemon closes chunks by the wall clock: a loaded machine makes fewer); the frames
    blocked anew, chunk by chunk of the copy, or with `json_frames` as a log before the blocks had them: a JSON
    message each (`FRAMES_SCHEMA`)."""
    with open(source, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        messages = [(channel.topic, message) for _, channel, message in reader.iter_messages(log_time_order=False)]
    schemas = summary.schemas
    with open(target, "wb") as out:
        mcap = McapFile(out)
        mcap.start("cranegw/test")
        for name, data in metadata.items():
            mcap.add_metadata(name, data)
        ids, blocks = {}, {}
        for c in summary.channels.values():
            schema = schemas[c.schema_id]
            if c.message_encoding == "protobuf" and json_frames:
                ids[c.topic], blocks[c.topic] = mcap.add_channel(c.topic, FRAMES_SCHEMA), block_class(schema.data)
            elif c.message_encoding == "protobuf":
                ids[c.topic], blocks[c.topic] = mcap.add_block_channel(c.topic, schema.data), block_class(schema.data)
            else:
                ids[c.topic] = mcap.add_channel(c.topic, json.loads(schema.data))
        logged = []       # (sequence, topic, log time, publish time, JSON bytes or a block's message)
        for topic, message in messages:
            if topic in blocks:
                logged += [(sequence, topic, log_time, publish, item) for sequence, log_time, publish, item
                           in block_messages(blocks[topic], message.data)]
            else:
                logged.append((message.sequence, topic, message.log_time, message.publish_time, message.data))
        for sequence, topic, log_time, publish, item in sorted(logged, key=lambda m: m[0]):
            if not keep(log_time):
                continue
            if topic in blocks and json_frames:
                mcap.add_message(ids[topic], log_time, encode_message({}, item), publish, sequence)
            elif topic in blocks:
                mcap.add_to_block(ids[topic], log_time, item, publish, sequence)
            else:
                mcap.add_message(ids[topic], log_time, item, publish, sequence)
            if sequence % every == 0:
                mcap.flush_chunk()
        mcap.finish()
    return target


@pytest.fixture(scope="module")
def layout(tmp_path_factory) -> Layout:
    log_dir = tmp_path_factory.mktemp("damage-demo")
    asyncio.run(run_demo(Config(), 0.6, 2.0, log_dir=str(log_dir)))
    [path] = log_files(log_dir)
    found = Layout(rewrite(path, log_dir / "chunked.mcap"))
    assert len(found.chunks) >= 4 and all(c[4] for c in found.chunks)
    return found


def sweep_offsets(layout: Layout) -> list[int]:
    size = len(layout.data)
    evenly = [round(i * (size - 1) / (SWEEP_OFFSETS - 1)) for i in range(SWEEP_OFFSETS)]
    chunks = [offset for start, end, *_ in layout.chunks
              for offset in (start, start + 3, start + 20, (start + end) // 2, end - 1)]
    ends = [0, 7, 8, 12, 40, size - 40, size - 30, size - 20, size - 9, size - 8, size - 1]
    return sorted(set(evenly + chunks + ends))


def _replay_json(path: Path, capsys, *extra: str) -> tuple[int, dict, str]:
    """The exit code, the JSON summary ({} if none) and stderr of `cranegw replay PATH --json`."""
    code = cli_main(["replay", str(path), "--json", *extra])
    captured = capsys.readouterr()
    return code, json.loads(captured.out) if captured.out.strip() else {}, captured.err


def test_a_log_with_its_frames_as_json_messages_reads_and_reruns_the_same(layout, tmp_path, capsys):
    """A log as written before the frames went in blocks (87765f4 and older): every frames message JSON."""
    old = rewrite(layout.path, tmp_path / "old.mcap", json_frames=True)
    with open(old, "rb") as stream:
        assert {c.message_encoding for c in make_reader(stream).get_summary().channels.values()} == {"json"}
    code, summary, _ = _replay_json(old, capsys)
    assert code == ExitCode.OK and summary["frames"] > 4 * len(layout.ticks)
    code, new_summary, _ = _replay_json(layout.path, capsys)
    for run in (summary, new_summary):
        run.pop("loss")
    assert summary == new_summary
    assert cli_main(["replay", str(old), "--rerun"]) == ExitCode.OK
    assert f"rerun: {len(layout.ticks)} commands compared, 0 differ" in capsys.readouterr().out
    def frames(path: Path) -> list[tuple]:
        return [(m.timestamp, m.arbitration_id, bytes(m.data), m.is_rx, m.channel) for m in can.LogReader(str(path))]
    assert frames(old) == frames(layout.path)


def test_a_byte_flipped_anywhere_is_reported_and_every_intact_chunk_is_read(layout, tmp_path, capsys):
    total = len(layout.ticks)
    offsets = sweep_offsets(layout)
    hit = set()
    for offset in offsets:
        path = layout.flipped(offset, tmp_path / "flipped.mcap")
        code, summary, err = _replay_json(path, capsys)
        chunk = layout.chunk_at(offset)
        intact = layout.ticks - (layout.chunks[chunk][4] if chunk is not None else set())
        where = f"byte {offset} (chunk {chunk})"
        assert code == ExitCode.DAMAGED_LOG, where
        assert "(exit 6" in err or "no readable ticks in a damaged log" in err, where
        if not summary:                      # a log without a single readable tick: said so on stderr
            assert not intact, where
            continue
        loss = summary["loss"]
        assert not loss["complete"] and loss["damaged"], where
        assert len(intact) <= summary["ticks"] <= total, where
        assert loss["ticks_read"] == summary["ticks"]
        if summary["ticks"] < total:
            hit.add(chunk)
            start, _end, start_ns, end_ns, _ = layout.chunks[chunk]
            lost = [d for f in loss["files"] for d in f["damage"] if d["messages_lost"]]
            assert any((d["offset"], d["start_ns"], d["end_ns"]) == (start, start_ns, end_ns) for d in lost), where
            assert loss["ticks_logged"] in (total, None), where
    assert hit == set(range(len(layout.chunks))), "a flip in every chunk loses (only) that chunk's ticks"


def test_the_flip_of_the_finding_a_third_into_the_file(layout, tmp_path, capsys):
    chunk = next(k for k, c in enumerate(layout.chunks) if c[1] > len(layout.data) // 3)
    offset = max(len(layout.data) // 3, layout.chunks[chunk][0] + 100)   # in a chunk's messages, not its index
    path = layout.flipped(offset, tmp_path / "third.mcap", 0xFF)
    assert cli_main(["replay", str(path)]) == ExitCode.DAMAGED_LOG
    out = capsys.readouterr().out
    kept = len(layout.ticks - layout.chunks[chunk][4])
    assert f"{kept} ticks read of {len(layout.ticks)} the files' summaries count" in out
    assert f"byte {layout.chunks[chunk][0]}: chunk {chunk + 1} of {len(layout.chunks)}" in out
    assert cli_main(["replay", str(path), "--allow-damaged"]) == ExitCode.OK
    assert "DAMAGED LOG" in capsys.readouterr().out


# where in the second chunk: its compressed messages, or its header's compression name (the record does not parse)
@pytest.mark.parametrize("where", ["messages", "header"])
def test_rerun_compares_up_to_the_first_lost_chunk_and_says_what_it_did_not(layout, tmp_path, capsys, where):
    second = layout.chunks[1]
    offset = (second[0] + second[1]) // 2 if where == "messages" else second[0] + 9 + 28
    path = layout.flipped(offset, tmp_path / "second.mcap")
    result = replay.rerun([path], replay.config_of([path]))
    assert result.gap is not None and result.gap.offset == second[0]
    assert result.ticks == len(layout.chunks[0][4]) and result.differing == 0
    assert result.ticks_after_gap == len(layout.ticks) - result.ticks - len(second[4])
    assert cli_main(["replay", str(path), "--rerun"]) == ExitCode.DAMAGED_LOG
    out = capsys.readouterr().out
    assert f"rerun: {result.ticks} commands compared (up to the first lost chunk), 0 differ" in out
    assert f"NOT COMPARED: everything from the first lost chunk on (second.mcap byte {second[0]})" in out
    assert f"{len(second[4])} ticks lost" in out
    assert cli_main(["replay", str(path), "--rerun", "--allow-damaged"]) == ExitCode.OK
    first = layout.chunks[0]
    path = layout.flipped((first[0] + first[1]) // 2, tmp_path / "first.mcap")
    assert cli_main(["replay", str(path), "--rerun"]) == ExitCode.DAMAGED_LOG
    assert "rerun: 0 commands compared (up to the first lost chunk)" in capsys.readouterr().out
    assert cli_main(["replay", str(path), "--rerun", "--allow-damaged"]) == ExitCode.FAILED   # nothing compared


def test_a_file_cut_short_is_named_so_and_read_to_its_last_whole_chunk(layout, tmp_path, capsys):
    cut_in = layout.chunks[-1]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(layout.data[:(cut_in[0] + cut_in[1]) // 2])
    code, summary, _ = _replay_json(cut, capsys)
    assert code == ExitCode.DAMAGED_LOG
    assert summary["ticks"] == len(layout.ticks - cut_in[4])
    [file] = summary["loss"]["files"]
    assert file["summary"] == "missing" and summary["loss"]["ticks_logged"] is None
    [damage] = file["damage"]
    assert damage["offset"] == cut_in[0] and "cut short" in damage["what"]
    assert damage["start_ns"] == layout.chunks[-2][3]
    assert cli_main(["replay", str(cut)]) == ExitCode.DAMAGED_LOG
    out = capsys.readouterr().out
    assert "cut.mcap: summary missing (the file is cut short)" in out and "unknown: a file has no intact summary" in out


def test_a_file_cut_short_is_scanned_past_a_damaged_chunk(layout, tmp_path, capsys):
    first, last = layout.chunks[0], layout.chunks[-1]
    data = bytearray(layout.data[:(last[0] + last[1]) // 2])
    data[first[0] + 3] ^= 0x40                      # the first chunk's length: nothing says where the next starts
    cut = tmp_path / "cut-damaged.mcap"
    cut.write_bytes(bytes(data))
    code, summary, _ = _replay_json(cut, capsys)
    assert code == ExitCode.DAMAGED_LOG
    assert summary["ticks"] == len(layout.ticks - first[4] - last[4])
    damage = summary["loss"]["files"][0]["damage"]
    assert "scanned forward for the next intact chunk" in damage[0]["what"] and damage[0]["offset"] == first[0]
    assert damage[0]["resumed_at"] == layout.chunks[1][0] and damage[0]["end_ns"] == layout.chunks[1][2]


def _split(layout: Layout, out_dir: Path) -> list[Path]:
    """The demo log as a rotated set of two files of one run, the chunks shared out between them."""
    out_dir.mkdir()
    split_ns = layout.chunks[len(layout.chunks) // 2][2]
    return [rewrite(layout.path, out_dir / f"cranegw-20261220T000000Z-{number:04d}.mcap", keep)
            for number, keep in enumerate((lambda t: t < split_ns, lambda t: t >= split_ns), 1)]


def test_a_rotated_set_names_the_damaged_file(layout, tmp_path, capsys):
    _, second = _split(layout, tmp_path / "set")
    assert cli_main(["replay", str(tmp_path / "set"), "--rerun"]) == ExitCode.OK      # the split reruns whole
    capsys.readouterr()
    data = bytearray(second.read_bytes())
    with open(second, "rb") as stream:
        index = min(make_reader(stream).get_summary().chunk_indexes, key=lambda i: i.chunk_start_offset)
    data[index.chunk_start_offset + index.chunk_length // 2] ^= 0x10
    second.write_bytes(bytes(data))
    code, summary, _ = _replay_json(tmp_path / "set", capsys)
    assert code == ExitCode.DAMAGED_LOG and 0 < summary["ticks"] < len(layout.ticks)
    damaged = [f for f in summary["loss"]["files"] if f["damage"]]
    assert [Path(f["file"]).name for f in damaged] == [second.name]
    assert damaged[0]["damage"][0]["file"] == second.name
    assert summary["loss"]["ticks_logged"] == len(layout.ticks)
    assert cli_main(["replay", str(tmp_path / "set"), "--rerun"]) == ExitCode.DAMAGED_LOG
    assert f"({second.name} byte {index.chunk_start_offset})" in capsys.readouterr().out


def test_python_can_log_reader_skips_the_damaged_chunk_and_warns(layout, tmp_path, caplog):
    second = layout.chunks[1]
    path = layout.flipped((second[0] + second[1]) // 2, tmp_path / "can.mcap")
    intact = sum(1 for _ in can.LogReader(str(layout.path)))
    with caplog.at_level(logging.WARNING, logger="cranegw.log.reader"):
        reader = can.LogReader(str(path))
        frames = sum(1 for _ in reader)
    assert 0 < frames < intact
    assert reader.health.damaged and reader.health.damage[0].offset == second[0]
    assert f"byte {second[0]}" in caplog.text


def test_an_intact_log_reports_complete(layout, capsys):
    code, summary, err = _replay_json(layout.path, capsys)
    assert code == ExitCode.OK and err == ""
    assert summary["loss"] == {"complete": True, "ticks_read": len(layout.ticks), "ticks_logged": len(layout.ticks),
                               "windowed": False, "damaged": False,
                               "files": [{"file": str(layout.path), "summary": "intact", "damage": []}]}


@pytest.mark.slow
@pytest.mark.parametrize("where", ["chunk", "summary", "header"])
def test_the_installed_entry_point_reports_damage_with_its_exit_code(layout, tmp_path, where):
    chunk = layout.chunks[1]
    offset = {"chunk": (chunk[0] + chunk[1]) // 2, "summary": len(layout.data) - 100, "header": 12}[where]
    path = layout.flipped(offset, tmp_path / f"{where}.mcap")
    run = subprocess.run([str(CRANEGW), "replay", str(path), "--json"], capture_output=True, text=True, timeout=120)
    assert run.returncode == ExitCode.DAMAGED_LOG, run.stderr
    assert "Traceback" not in run.stderr and "the log is damaged (exit 6" in run.stderr
    loss = json.loads(run.stdout)["loss"]
    assert not loss["complete"] and loss["files"][0]["damage"]
    run = subprocess.run([str(CRANEGW), "replay", str(path), "--rerun", "--allow-damaged"], capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == ExitCode.OK, run.stdout + run.stderr
    assert "DAMAGED LOG" in run.stdout and "Traceback" not in run.stderr


def test_the_data_section_crc_is_the_one_mcaps_own_reader_checks(layout, tmp_path):
    records = list(StreamReader(str(layout.path), validate_crcs=True).records)
    [end] = [r for r in records if isinstance(r, DataEnd)]
    assert end.data_section_crc != 0
    config = next(m for m in records if isinstance(m, Metadata) and m.name == "cranegw.config")
    offset = layout.data.index(next(iter(config.metadata.values())).encode())   # in the config's text
    with pytest.raises(CRCValidationError):
        list(StreamReader(str(layout.flipped(offset, tmp_path / "config.mcap")), validate_crcs=True).records)


def test_a_damaged_config_record_is_named_and_a_rerun_needs_config(layout, tmp_path, capsys):
    with open(layout.path, "rb") as stream:
        [index] = [m for m in make_reader(stream).get_summary().metadata_indexes if m.name == "cranegw.config"]
    path = layout.flipped(index.offset + 9 + 2, tmp_path / "config.mcap")      # its name's length: it cannot parse
    code, summary, err = _replay_json(path, capsys)
    assert code == ExitCode.DAMAGED_LOG and summary["ticks"] == len(layout.ticks)
    [damage] = summary["loss"]["files"][0]["damage"]
    assert damage["offset"] == index.offset and not damage["messages_lost"]
    assert "default's settle rule" in err
    assert cli_main(["replay", str(path), "--rerun"]) == ExitCode.DAMAGED_LOG
    assert "rerun with --config" in capsys.readouterr().err
