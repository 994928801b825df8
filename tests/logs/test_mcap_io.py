"""The MCAP writer and the tolerant reader, checked against the `mcap` library's own readers."""
from __future__ import annotations

import base64
import io
import json
import struct

import numpy as np
import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader

from demodiffusion_core.logs.mcap_io import (
    FOXGLOVE_SCHEMA_NAMES,
    McapLogError,
    McapLogWriter,
    complete_prefix_length,
    foxglove_schema,
    read_mcap,
    timestamp,
)

COUNTER = {"type": "object", "properties": {"i": {"type": "integer"}, "v": {"type": "array"}}}


def _transform(i: int) -> dict:
    return {"transforms": [{"timestamp": timestamp(i), "parent_frame_id": "robot_base", "child_frame_id": "link",
                            "translation": {"x": 0.1 * i, "y": 0.0, "z": 0.0},
                            "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}]}


def _write(path, n: int = 300, chunk_size: int = 2000, close: bool = True) -> McapLogWriter:
    w = McapLogWriter(path, chunk_size=chunk_size, flush_seconds=60.0)
    w.channel("/count", "test.Counter", COUNTER)
    w.channel("/tf", "foxglove.FrameTransforms")
    w.metadata("run", {"method": "kinematic", "noise_level": 0.25})
    for i in range(n):
        w.write("/count", {"i": i, "v": np.arange(3.0) * i}, log_time_ns=1_000_000 * i)
        w.write("/tf", _transform(i), log_time_ns=1_000_000 * i)
    w.attachment("note.txt", "text/plain", b"hello", log_time_ns=0)
    if close:
        w.close()
    return w


def test_file_opens_with_the_mcap_reader(tmp_path) -> None:
    path = tmp_path / "a.mcap"
    _write(path)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {"test.Counter", "foxglove.FrameTransforms"}
        assert all(s.encoding == "jsonschema" for s in schemas.values())
        assert json.loads(schemas["foxglove.FrameTransforms"].data)["title"] == "foxglove.FrameTransforms"
        assert json.loads(schemas["test.Counter"].data) == COUNTER
        assert {c.topic: c.message_encoding for c in summary.channels.values()} == {"/count": "json", "/tf": "json"}
        counts = {summary.channels[k].topic: v for k, v in summary.statistics.channel_message_counts.items()}
        assert counts == {"/count": 300, "/tf": 300}
        # small chunks: many of them, none much bigger than the limit
        assert len(summary.chunk_indexes) > 10
        assert max(c.uncompressed_size for c in summary.chunk_indexes) < 2000 + 1000
        values = [json.loads(m.data) for _, c, m in reader.iter_messages(topics=["/count"])]
        assert [v["i"] for v in values] == list(range(300))
        assert values[7]["v"] == [0.0, 7.0, 14.0]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta == {"run": {"method": "kinematic", "noise_level": "0.25"}}
        assert [(a.name, a.media_type, a.data) for a in reader.iter_attachments()] == [("note.txt", "text/plain", b"hello")]


def test_tolerant_reader_agrees_on_a_complete_file(tmp_path) -> None:
    path = tmp_path / "a.mcap"
    _write(path)
    contents = read_mcap(path)
    assert contents.complete and contents.readable_bytes == contents.file_bytes
    assert contents.topics == {"/count": "test.Counter", "/tf": "foxglove.FrameTransforms"}
    assert [m.data["i"] for m in contents.on("/count")] == list(range(300))
    assert [m.sequence for m in contents.on("/tf")] == list(range(300))
    assert contents.on("/tf")[5].data == _transform(5)
    assert contents.on("/count")[4].log_time_ns == 4_000_000
    assert contents.metadata["run"]["noise_level"] == "0.25"
    assert contents.attachments[0].data == b"hello"


def _chunk_ends_and_counts(data: bytes) -> list[tuple[int, int]]:
    """(end offset, message count) of every chunk, from mcap's own summary and records."""
    reader = make_reader(io.BytesIO(data))
    out = []
    for index in reader.get_summary().chunk_indexes:
        start = index.chunk_start_offset
        record = next(iter(StreamReader(io.BytesIO(data[start:start + index.chunk_length]), skip_magic=True,
                                        emit_chunks=True).records))
        assert isinstance(record, Chunk)
        records = StreamReader(io.BytesIO(data[start:start + index.chunk_length]), skip_magic=True).records
        n = 0
        try:
            for r in records:
                n += isinstance(r, Message)
        except EndOfFile:
            pass
        out.append((start + index.chunk_length, n))
    return out


def test_a_cut_file_reads_up_to_its_last_complete_chunk(tmp_path) -> None:
    """Cut the file anywhere: the reader never fails and returns exactly the messages of
    the chunks that end before the cut (as mcap's own chunk index says)."""
    path = tmp_path / "a.mcap"
    _write(path, n=120)
    data = path.read_bytes()
    chunks = _chunk_ends_and_counts(data)
    assert sum(n for _, n in chunks) == 240
    cut_path = tmp_path / "cut.mcap"
    cuts = sorted(set(np.linspace(8, len(data) - 1, 70).astype(int)) | {end for end, _ in chunks} | {e - 1 for e, _ in chunks})
    for cut in cuts:
        cut_path.write_bytes(data[:cut])
        contents = read_mcap(cut_path)
        expected = sum(n for end, n in chunks if end <= cut)
        assert len(contents.messages) == expected, cut
        assert not contents.complete
    # the closing magic cut off: not complete either, every message still there
    cut_path.write_bytes(data[:-3])
    contents = read_mcap(cut_path)
    assert not contents.complete and len(contents.messages) == 240


def test_an_open_file_is_readable_up_to_the_last_flush(tmp_path) -> None:
    """While the writer is still open (as if the process died now), the chunks flushed
    so far are on disk: both this reader and mcap's stream reader see them."""
    path = tmp_path / "a.mcap"
    w = _write(path, n=100, chunk_size=10_000_000, close=False)  # nothing flushed by size
    w.flush()
    w.write("/count", {"i": 100, "v": []}, log_time_ns=1)  # in an unflushed chunk
    contents = read_mcap(path)
    assert not contents.complete
    assert contents.count("/count") == 100 and contents.count("/tf") == 100
    seen = 0
    with pytest.raises((EndOfFile, struct.error)):  # mcap's stream reader needs a footer to stop
        for record in StreamReader(str(path)).records:
            seen += isinstance(record, Message)
    assert seen == 200
    w.close()
    assert read_mcap(path).count("/count") == 101


def test_chunks_older_than_flush_seconds_are_written(tmp_path, monkeypatch) -> None:
    import demodiffusion_core.logs.mcap_io as mcap_io

    clock = [0.0]
    monkeypatch.setattr(mcap_io.time, "monotonic", lambda: clock[0])
    w = McapLogWriter(tmp_path / "a.mcap", chunk_size=10_000_000, flush_seconds=0.5)
    w.channel("/count", "test.Counter", COUNTER)
    w.write("/count", {"i": 0}, log_time_ns=0)
    assert read_mcap(w.path).count("/count") == 0
    clock[0] = 0.6
    w.write("/count", {"i": 1}, log_time_ns=1)
    assert read_mcap(w.path).count("/count") == 2
    w.close()


def test_json_encoding_of_numpy_bytes_and_non_finite(tmp_path) -> None:
    path = tmp_path / "a.mcap"
    with McapLogWriter(path) as w:
        w.channel("/img", "foxglove.CompressedImage")
        w.write("/img", {"timestamp": timestamp(1_500_000_000), "frame_id": "cam", "data": b"\xff\xd8\x00",
                         "format": "jpeg", "extra": np.array([1.0, np.nan, np.inf]), "n": np.int64(3),
                         "plain": [float("nan"), 2.0], "flag": np.bool_(True)}, log_time_ns=5)
    with open(path, "rb") as f:
        [(_, _, message)] = list(make_reader(f).iter_messages())
    decoded = json.loads(message.data)
    assert base64.b64decode(decoded["data"]) == b"\xff\xd8\x00"
    assert decoded["timestamp"] == {"sec": 1, "nsec": 500_000_000}
    assert decoded["extra"] == [1.0, None, None] and decoded["n"] == 3
    assert decoded["plain"] == [None, 2.0] and decoded["flag"] is True


@pytest.mark.parametrize("name", FOXGLOVE_SCHEMA_NAMES)
def test_foxglove_schemas_are_json_schemas_named_as_foxglove_names_them(name) -> None:
    schema = foxglove_schema(name)
    assert schema["title"] == name and schema["type"] == "object" and set(schema["required"]) <= set(schema["properties"])
    json.dumps(schema)


def test_foxglove_field_layout() -> None:
    """The fields Foxglove's 3D and Image panels read (from the Foxglove schema docs)."""
    tf = foxglove_schema("foxglove.FrameTransforms")["properties"]["transforms"]["items"]
    assert set(tf["properties"]) == {"timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"}
    assert set(tf["properties"]["rotation"]["properties"]) == {"x", "y", "z", "w"}
    image = foxglove_schema("foxglove.CompressedImage")["properties"]
    assert image["data"] == {"type": "string", "contentEncoding": "base64"}
    entity = foxglove_schema("foxglove.SceneUpdate")["properties"]["entities"]["items"]["properties"]
    for key in ("timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata", "arrows", "cubes", "spheres",
                "cylinders", "lines", "triangles", "texts", "models"):
        assert key in entity
    assert set(entity["lines"]["items"]["properties"]) >= {"type", "pose", "thickness", "scale_invariant", "points", "color"}


def test_bad_use_and_bad_files(tmp_path) -> None:
    path = tmp_path / "a.mcap"
    with McapLogWriter(path) as w:
        with pytest.raises(McapLogError, match="not registered"):
            w.write("/nope", {}, log_time_ns=0)
        w.channel("/a", "test.Counter", COUNTER)
        with pytest.raises(McapLogError, match="already registered with schema"):
            w.channel("/a", "foxglove.FrameTransforms")
        with pytest.raises(McapLogError, match="different definitions"):
            w.channel("/b", "test.Counter", {"type": "object"})
        with pytest.raises(McapLogError, match="unknown Foxglove schema"):
            w.channel("/c", "foxglove.Nope")
        with pytest.raises(McapLogError, match="cannot encode a set"):
            w.write("/a", {"i": {1, 2}}, log_time_ns=0)
        w.write("/a", {"i": 1}, log_time_ns=0)
    with pytest.raises(McapLogError, match="closed"):
        w.write("/a", {"i": 1}, log_time_ns=0)
    with pytest.raises(McapLogError, match="already exists"):
        McapLogWriter(path)
    assert read_mcap(path).count("/a") == 1  # the existing log was left alone
    not_mcap = tmp_path / "x.mcap"
    not_mcap.write_bytes(b"PK\x03\x04 not an mcap")
    with pytest.raises(McapLogError, match="not an MCAP file"):
        read_mcap(not_mcap)
    with pytest.raises(McapLogError, match="cannot read"):
        read_mcap(tmp_path / "missing.mcap")


def test_a_damaged_chunk_is_an_error_not_a_short_file(tmp_path) -> None:
    path = tmp_path / "a.mcap"
    _write(path, n=50)
    data = bytearray(path.read_bytes())
    end, _ = _chunk_ends_and_counts(bytes(data))[1]
    data[end - 5] ^= 0xFF  # inside the second chunk's compressed data
    path.write_bytes(bytes(data))
    assert complete_prefix_length(bytes(data))[1]  # the framing is intact
    with pytest.raises(McapLogError, match="corrupt"):
        read_mcap(path)
