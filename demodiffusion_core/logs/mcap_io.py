"""MCAP files that Foxglove opens as they are, written so that a crash leaves them readable.

Writing (`McapLogWriter`):
- every message is JSON (`message_encoding="json"`) on a channel whose schema is a JSON
  schema (`schema_encoding="jsonschema"`); the well-known Foxglove types
  (`foxglove.FrameTransforms`, `foxglove.CompressedImage`, `foxglove.SceneUpdate`, ...)
  are registered under their Foxglove names (`foxglove_schema`), so the 3D and Image
  panels recognise them; binary fields (an image's `data`) are base64 strings, as
  Foxglove expects for JSON;
- messages are grouped in small chunks; each chunk is written and the file flushed to the
  operating system as soon as it is full (`chunk_size` bytes) or older than
  `flush_seconds`, so a killed process leaves every chunk flushed so far readable
  (the OS keeps what was written; `fsync=True` also survives a power loss);
- metadata records (string maps) and attachments are written at once and flushed.

Reading (`read_mcap`) is tolerant: a file cut short (no footer, no summary, a record half
written) is read up to its last complete record, and `McapContents.complete` says
whether the footer was there. Any other damage raises `McapLogError`.

Times are integer nanoseconds (`log_time_ns`), as MCAP stores them.
"""
from __future__ import annotations

import base64
import io
import json
import math
import os
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Iterator, Mapping

import numpy as np
from mcap.exceptions import EndOfFile
from mcap.records import Attachment, Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from demodiffusion_core.errors import DemoDiffusionError

#: The 8 bytes every MCAP file starts (and, when complete, ends) with.
MCAP_MAGIC = b"\x89MCAP0\r\n"
JSON_ENCODING = "json"
JSON_SCHEMA_ENCODING = "jsonschema"
_RECORD_HEADER = struct.Struct("<BQ")  # opcode, length
_FOOTER_OPCODE = 0x02
_COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class McapLogError(DemoDiffusionError):
    """An MCAP log could not be written or read as asked."""


# ----------------------------------------------------------------- JSON encoding


def to_json_value(value: Any) -> Any:
    """A JSON-ready copy of `value`: numpy arrays and scalars become lists and numbers,
    tuples lists, bytes base64 strings; NaN and infinities become null (JSON has none)."""
    if isinstance(value, np.ndarray):
        return to_json_value(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer, int)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, (bytes, bytearray, memoryview)):
        return base64.b64encode(bytes(value)).decode("ascii")
    if isinstance(value, Mapping):
        return {str(k): to_json_value(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_json_value(v) for v in value]
    if value is None or isinstance(value, str):
        return value
    raise McapLogError(f"cannot encode a {type(value).__name__} as JSON; expected numbers, strings, arrays, lists or dicts")


def _json_default(value: Any) -> Any:
    """What `json` cannot encode itself: numpy arrays and scalars, bytes."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "f" and not np.isfinite(value).all():
            return to_json_value(value)
        return value.tolist()
    if isinstance(value, (np.generic, bytes, bytearray, memoryview)):
        return to_json_value(value)
    raise McapLogError(f"cannot encode a {type(value).__name__} as JSON; expected numbers, strings, arrays, lists or dicts")


def encode_json(message: Mapping[str, Any]) -> bytes:
    """Compact UTF-8 JSON of a message (values as `to_json_value` converts them)."""
    try:
        text = json.dumps(message, separators=(",", ":"), allow_nan=False, default=_json_default)
    except ValueError as exc:  # a non-finite float outside numpy arrays: the slow, thorough path
        if isinstance(exc, McapLogError):
            raise
        text = json.dumps(to_json_value(message), separators=(",", ":"), allow_nan=False)
    return text.encode("utf-8")


def timestamp(log_time_ns: int) -> dict[str, int]:
    """Foxglove `time` ({sec, nsec}) of a time in nanoseconds."""
    sec, nsec = divmod(int(log_time_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


# ------------------------------------------------------ Foxglove JSON schemas

def _number(description: str = "") -> dict:
    return {"type": "number", "description": description} if description else {"type": "number"}


def _object(title: str, properties: Mapping[str, dict], required: tuple[str, ...] | None = None) -> dict:
    out = {"title": title, "type": "object", "properties": dict(properties)}
    out["required"] = list(properties) if required is None else list(required)
    return out


def _array(items: dict) -> dict:
    return {"type": "array", "items": items}


_TIME = {"type": "object", "title": "time", "properties": {
    "sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}
_DURATION = {"type": "object", "title": "duration", "properties": {
    "sec": {"type": "integer"}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}
_VECTOR3 = _object("foxglove.Vector3", {a: _number() for a in "xyz"})
_POINT3 = _object("foxglove.Point3", {a: _number() for a in "xyz"})
_QUATERNION = _object("foxglove.Quaternion", {a: _number() for a in "xyzw"})
_POSE = _object("foxglove.Pose", {"position": _VECTOR3, "orientation": _QUATERNION})
_COLOR = _object("foxglove.Color", {c: _number("between 0 and 1") for c in "rgba"})
_KEY_VALUE = _object("foxglove.KeyValuePair", {"key": {"type": "string"}, "value": {"type": "string"}})
_FRAME_TRANSFORM = _object("foxglove.FrameTransform", {
    "timestamp": _TIME, "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
    "translation": _VECTOR3, "rotation": _QUATERNION})
_SPHERE = _object("foxglove.SpherePrimitive", {"pose": _POSE, "size": _VECTOR3, "color": _COLOR})
_LINE = _object("foxglove.LinePrimitive", {
    "type": {"title": "foxglove.LineType", "oneOf": [
        {"title": "LINE_STRIP", "const": 0}, {"title": "LINE_LOOP", "const": 1}, {"title": "LINE_LIST", "const": 2}]},
    "pose": _POSE, "thickness": _number("metres, or pixels when scale_invariant"),
    "scale_invariant": {"type": "boolean"}, "points": _array(_POINT3), "color": _COLOR,
    "colors": _array(_COLOR), "indices": _array({"type": "integer", "minimum": 0})})
#: Primitive arrays of a SceneEntity; those this project writes (spheres, lines) are
#: spelled out, the others are declared as arrays of objects and always sent empty.
_OTHER_PRIMITIVES = ("arrows", "cubes", "cylinders", "triangles", "texts", "models")
_SCENE_ENTITY = _object("foxglove.SceneEntity", {
    "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"}, "lifetime": _DURATION,
    "frame_locked": {"type": "boolean"}, "metadata": _array(_KEY_VALUE),
    "spheres": _array(_SPHERE), "lines": _array(_LINE),
    **{name: _array({"type": "object"}) for name in _OTHER_PRIMITIVES}})
_SCENE_DELETION = _object("foxglove.SceneEntityDeletion", {
    "timestamp": _TIME, "type": {"title": "foxglove.SceneEntityDeletionType", "oneOf": [
        {"title": "MATCHING_ID", "const": 0}, {"title": "ALL", "const": 1}]}, "id": {"type": "string"}})

_FOXGLOVE_SCHEMAS: dict[str, dict] = {
    "foxglove.FrameTransforms": _object("foxglove.FrameTransforms", {"transforms": _array(_FRAME_TRANSFORM)}),
    "foxglove.FrameTransform": _FRAME_TRANSFORM,
    "foxglove.CompressedImage": _object("foxglove.CompressedImage", {
        "timestamp": _TIME, "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string", "description": "jpeg, png, webp or avif"}}),
    "foxglove.SceneUpdate": _object("foxglove.SceneUpdate", {
        "deletions": _array(_SCENE_DELETION), "entities": _array(_SCENE_ENTITY)}),
}
FOXGLOVE_SCHEMA_NAMES: tuple[str, ...] = tuple(_FOXGLOVE_SCHEMAS)


def foxglove_schema(name: str) -> dict:
    """The JSON schema of a well-known Foxglove message type, by its Foxglove name."""
    if name not in _FOXGLOVE_SCHEMAS:
        raise McapLogError(f"unknown Foxglove schema {name!r}; expected one of {', '.join(FOXGLOVE_SCHEMA_NAMES)}")
    return json.loads(json.dumps(_FOXGLOVE_SCHEMAS[name]))  # a private copy


def vector3(xyz: Any) -> dict[str, float]:
    """Foxglove's {x, y, z} of a 3-vector."""
    x, y, z = (float(v) for v in xyz)
    return {"x": x, "y": y, "z": z}


def points3(points: Any) -> list[dict[str, float]]:
    """Foxglove points ({x, y, z} each) of an (N, 3) array."""
    return [{"x": x, "y": y, "z": z} for x, y, z in np.asarray(points, dtype=np.float64).reshape(-1, 3).tolist()]


def quaternion_xyzw(quat_wxyz: Any) -> dict[str, float]:
    """Foxglove's {x, y, z, w} of a (4,) quat_wxyz."""
    w, x, y, z = (float(v) for v in np.asarray(quat_wxyz, dtype=np.float64).reshape(4))
    return {"x": x, "y": y, "z": z, "w": w}


def color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": float(r), "g": float(g), "b": float(b), "a": float(a)}


def scene_entity(entity_id: str, log_time_ns: int, frame_id: str, *, spheres: list[dict] | None = None,
                 lines: list[dict] | None = None, metadata: Mapping[str, str] | None = None,
                 frame_locked: bool = False, **others: list[dict]) -> dict:
    """A `foxglove.SceneEntity` with every primitive array present (empty where unused);
    `others` fills the other primitive arrays (cubes, cylinders, triangles, texts, ...)."""
    unknown = set(others) - set(_OTHER_PRIMITIVES)
    if unknown:
        raise McapLogError(f"scene entity {entity_id!r}: unknown primitives {sorted(unknown)}; expected "
                           f"spheres, lines or {', '.join(_OTHER_PRIMITIVES)}")
    entity = {"timestamp": timestamp(log_time_ns), "frame_id": frame_id, "id": entity_id,
              "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": bool(frame_locked),
              "metadata": [{"key": k, "value": str(v)} for k, v in (metadata or {}).items()],
              "spheres": spheres or [], "lines": lines or []}
    entity.update({name: list(others.get(name) or []) for name in _OTHER_PRIMITIVES})
    return entity


# ---------------------------------------------------------------------- writer


class McapLogWriter:
    """Stream messages into an MCAP file, chunk by chunk, flushing each chunk.

    Args:
        path: the file to create (its folder is created); an existing file is an error
            unless `overwrite`.
        chunk_size: bytes of message data per chunk before it is written (small, so a
            crash loses little).
        flush_seconds: a chunk older than this is written with the next message.
        compression: "zstd", "lz4" or "none" (per chunk).
        fsync: also fsync after each chunk (survives a power loss, not only a crash).
        profile: the MCAP header's profile ("" for plain JSON files).

    Use as a context manager, or call `close()`: it writes the summary and footer. A
    file never closed (the process died) is still readable with `read_mcap`.
    """

    def __init__(self, path: str | os.PathLike, *, chunk_size: int = 64 * 1024, flush_seconds: float = 1.0,
                 compression: str = "zstd", fsync: bool = False, profile: str = "", overwrite: bool = False) -> None:
        if chunk_size < 1:
            raise McapLogError(f"chunk_size: {chunk_size}, expected at least 1 byte")
        if not flush_seconds > 0:
            raise McapLogError(f"flush_seconds: {flush_seconds}, expected > 0")
        if compression not in _COMPRESSIONS:
            raise McapLogError(f"compression: {compression!r}, expected one of {', '.join(_COMPRESSIONS)}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._file = open(self.path, "wb" if overwrite else "xb")
        except FileExistsError as exc:
            raise McapLogError(f"{self.path}: already exists; expected a new log file (or overwrite=True)") from exc
        self._chunk_size = int(chunk_size)
        self._flush_seconds = float(flush_seconds)
        self._fsync = fsync
        # mcap never closes a chunk by itself (huge limit): this class decides when.
        self._writer = Writer(self._file, chunk_size=1 << 62, compression=_COMPRESSIONS[compression])
        self._writer.start(profile=profile, library="demodiffusion-studio")
        self._schemas: dict[str, tuple[int, str]] = {}  # schema name -> (id, JSON text)
        self._channels: dict[str, tuple[int, str]] = {}  # topic -> (channel id, schema name)
        self._sequence: dict[int, int] = {}
        self._pending = 0
        self._pending_messages = 0
        self._chunk_started = time.monotonic()
        self.message_count = 0
        self.chunks_written = 0
        self._closed = False
        self.flush()

    # -- registration

    def channel(self, topic: str, schema_name: str, schema: Mapping[str, Any] | None = None) -> int:
        """Register (once) a JSON topic with a named JSON schema; returns its channel id.

        `schema` defaults to the Foxglove schema of that name (`foxglove_schema`)."""
        self._check_open()
        if topic in self._channels:
            channel_id, known = self._channels[topic]
            if known != schema_name:
                raise McapLogError(f"topic {topic!r}: already registered with schema {known!r}, not {schema_name!r}")
            return channel_id
        text = json.dumps(schema if schema is not None else foxglove_schema(schema_name), sort_keys=True)
        if schema_name in self._schemas:
            schema_id, known_text = self._schemas[schema_name]
            if known_text != text:
                raise McapLogError(f"schema {schema_name!r}: registered twice with different definitions")
        else:
            schema_id = self._writer.register_schema(schema_name, JSON_SCHEMA_ENCODING, text.encode("utf-8"))
            self._schemas[schema_name] = (schema_id, text)
            self._pending += len(text)
        channel_id = self._writer.register_channel(topic, JSON_ENCODING, schema_id)
        self._channels[topic] = (channel_id, schema_name)
        self._sequence[channel_id] = 0
        return channel_id

    # -- writing

    def write(self, topic: str, message: Mapping[str, Any], log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Append one JSON message on a registered topic (`channel` first)."""
        self._check_open()
        if topic not in self._channels:
            raise McapLogError(f"topic {topic!r}: not registered; call channel(topic, schema_name) first")
        if log_time_ns < 0:
            raise McapLogError(f"log_time_ns: {log_time_ns}, expected >= 0 (nanoseconds)")
        channel_id = self._channels[topic][0]
        data = encode_json(message)
        self._writer.add_message(channel_id, log_time=int(log_time_ns), data=data,
                                 publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
                                 sequence=self._sequence[channel_id])
        self._sequence[channel_id] += 1
        self.message_count += 1
        self._pending_messages += 1
        self._pending += len(data) + 31  # message record overhead
        if self._pending >= self._chunk_size or time.monotonic() - self._chunk_started >= self._flush_seconds:
            self.flush()

    def metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Write a metadata record (values converted to strings: str as is, others as JSON)."""
        self._check_open()
        as_text = {str(k): v if isinstance(v, str) else json.dumps(to_json_value(v)) for k, v in data.items()}
        self._writer.add_metadata(name, as_text)
        self._sync()

    def attachment(self, name: str, media_type: str, data: bytes, log_time_ns: int) -> None:
        """Write an attachment (a file carried inside the log)."""
        self._check_open()
        self._writer.add_attachment(create_time=int(log_time_ns), log_time=int(log_time_ns), name=name,
                                    media_type=media_type, data=bytes(data))
        self._sync()

    def flush(self) -> None:
        """Write the chunk in progress (if any) and flush the file to the OS."""
        if self._closed:
            return
        if self._pending_messages:
            self.chunks_written += 1
        self._writer.flush()
        self._sync()
        self._pending = 0
        self._pending_messages = 0
        self._chunk_started = time.monotonic()

    def close(self) -> None:
        """Write the last chunk, the summary and the footer, and close the file."""
        if self._closed:
            return
        try:
            self._writer.finish()
            self._sync()
        finally:
            self._closed = True
            self._file.close()

    def _sync(self) -> None:
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())

    def _check_open(self) -> None:
        if self._closed:
            raise McapLogError(f"{self.path}: the log is closed")

    def __enter__(self) -> "McapLogWriter":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


# ---------------------------------------------------------------------- reader


@dataclass(frozen=True)
class McapMessage:
    """One message read back: topic, schema name, times (ns) and the decoded JSON."""

    topic: str
    schema_name: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: Any


@dataclass(frozen=True)
class McapAttachment:
    name: str
    media_type: str
    log_time_ns: int
    data: bytes


@dataclass(frozen=True)
class McapContents:
    """What a (possibly truncated) MCAP file holds.

    Attributes:
        path: the file.
        complete: the footer was there (the writer closed the file).
        profile: the header's profile.
        messages: in file order (per topic, in the order written).
        metadata: metadata records by name (a later record of the same name wins).
        attachments: in file order.
        schemas: schema name -> encoding.
        topics: topic -> schema name, for every channel seen.
        readable_bytes: length of the prefix made of complete records.
        file_bytes: size of the file.
    """

    path: Path
    complete: bool
    profile: str
    messages: tuple[McapMessage, ...]
    metadata: dict[str, dict[str, str]]
    attachments: tuple[McapAttachment, ...]
    schemas: dict[str, str]
    topics: dict[str, str]
    readable_bytes: int
    file_bytes: int

    def on(self, topic: str) -> tuple[McapMessage, ...]:
        """Messages of one topic, in order (empty when the topic has none)."""
        return tuple(m for m in self.messages if m.topic == topic)

    def count(self, topic: str) -> int:
        return len(self.on(topic))


def complete_prefix_length(data: bytes) -> tuple[int, bool]:
    """Length of the longest prefix of an MCAP file made of whole records (with the
    closing magic after a footer), and whether it ends with the footer. Only the record
    framing (opcode, length) is trusted here."""
    if not data.startswith(MCAP_MAGIC):
        raise McapLogError(f"not an MCAP file: it starts with {data[:8]!r}, expected the MCAP magic {MCAP_MAGIC!r}")
    pos = len(MCAP_MAGIC)
    while pos + _RECORD_HEADER.size <= len(data):
        opcode, length = _RECORD_HEADER.unpack_from(data, pos)
        end = pos + _RECORD_HEADER.size + length
        if end > len(data):
            break
        if opcode == _FOOTER_OPCODE:
            if data[end:end + len(MCAP_MAGIC)] == MCAP_MAGIC:
                return end + len(MCAP_MAGIC), True
            break  # the closing magic is cut: read as an unfinished file, without the footer
        pos = end
    return pos, False


class _TrackedBytes(io.BytesIO):
    """An in-memory stream that remembers the size of the last read."""

    last_request = -1

    def read(self, size: int | None = -1) -> bytes:
        self.last_request = -1 if size is None else size
        return super().read(size)

    def ended_at_record_boundary(self) -> bool:
        return self.last_request == 1 and self.tell() == len(self.getbuffer())


def _records(data: bytes, prefix: int, path: Path) -> Iterator[Any]:
    body = _TrackedBytes(data[len(MCAP_MAGIC):prefix])
    reader = StreamReader(body, skip_magic=True, validate_crcs=True)
    try:
        yield from reader.records
    except EndOfFile as exc:
        # mcap's stream reader reads until a footer; without one it ends with EndOfFile,
        # which is fine when it was reading the next record's opcode (1 byte) at the end
        # of the prefix, and damage anywhere else
        if not body.ended_at_record_boundary():
            raise McapLogError(f"{path}: damaged MCAP record (a record is shorter than its length field)") from exc
    except Exception as exc:  # noqa: BLE001 - zstd, lz4, struct, CRC: any failure inside whole records is damage
        raise McapLogError(f"{path}: damaged MCAP record ({type(exc).__name__}: {exc}); the file is corrupt, not only cut short") from exc


def _read_framed(path: str | os.PathLike) -> tuple[Path, bytes, int, bool]:
    """(path, the file's bytes, its complete-record prefix length, whether it has a footer)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise McapLogError(f"{path}: cannot read ({exc})") from exc
    prefix, has_footer = complete_prefix_length(data)
    return path, data, prefix, has_footer


def read_mcap(path: str | os.PathLike, *, decode: bool = True) -> McapContents:
    """Read an MCAP file, tolerating a cut-off end (see the module docstring). The whole
    file is read into memory (a rollout log is a few MB).

    Args:
        path: the file.
        decode: parse JSON messages (others are returned as bytes); when False every
            message's `data` is its raw bytes.
    """
    path, data, prefix, has_footer = _read_framed(path)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[McapMessage] = []
    metadata: dict[str, dict[str, str]] = {}
    attachments: list[McapAttachment] = []
    profile = ""
    complete = False
    for record in _records(data, prefix, path):
        if isinstance(record, Header):
            profile = record.profile
        elif isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message):
            messages.append(_decode(record, channels, schemas, decode, path))
        elif isinstance(record, Metadata):
            metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Attachment):
            attachments.append(McapAttachment(record.name, record.media_type, record.log_time, bytes(record.data)))
        elif isinstance(record, Footer):
            complete = True
    return McapContents(
        path=path, complete=complete and has_footer, profile=profile, messages=tuple(messages), metadata=metadata,
        attachments=tuple(attachments), schemas={s.name: s.encoding for s in schemas.values()},
        topics={c.topic: (schemas[c.schema_id].name if c.schema_id in schemas else "") for c in channels.values()},
        readable_bytes=prefix, file_bytes=len(data))


def _decode(record: Message, channels: dict[int, Channel], schemas: dict[int, Schema], decode: bool, path: Path) -> McapMessage:
    channel = channels.get(record.channel_id)
    if channel is None:
        raise McapLogError(f"{path}: message on channel {record.channel_id}, which no channel record defines")
    schema = schemas.get(channel.schema_id)
    payload: Any = bytes(record.data)
    if decode and channel.message_encoding == JSON_ENCODING:
        try:
            payload = json.loads(payload)
        except ValueError as exc:
            raise McapLogError(f"{path}: message on {channel.topic!r} is not valid JSON ({exc})") from exc
    return McapMessage(channel.topic, schema.name if schema else "", record.log_time, record.publish_time,
                       record.sequence, payload)


# ---------------------------------------------------------------------- recovery


@dataclass(frozen=True)
class RecoveryReport:
    """What `recover_mcap` did.

    Attributes:
        path: the file.
        recovered: it was rewritten (False: it was complete already, left as it was).
        messages: messages kept.
        bytes_before, bytes_after: file sizes.
    """

    path: Path
    recovered: bool
    messages: int
    bytes_before: int
    bytes_after: int


def recover_mcap(path: str | os.PathLike, metadata: Mapping[str, Mapping[str, str]] | None = None) -> RecoveryReport:
    """Make a file a process left unfinished (killed mid-write: no summary, no footer)
    readable by every MCAP reader, including the indexed `mcap.reader.make_reader(...)
    .iter_messages()`: every complete record is copied, in order, into a new file that
    gets a summary and a footer, which then replaces the old one atomically. A complete
    file is left untouched.

    Args:
        path: the file.
        metadata: extra metadata records (name -> string map) to append, e.g. why the
            file was cut.
    """
    path, data, prefix, has_footer = _read_framed(path)
    if has_footer:
        return RecoveryReport(path, False, -1, len(data), len(data))
    temp = path.with_name(f".{path.name}.recovering")
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    count = 0
    with open(temp, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        profile, library = "", "demodiffusion-studio (recovered)"
        started = False
        for record in _records(data, prefix, path):
            if isinstance(record, Header):
                profile = record.profile
                writer.start(profile=profile, library=library)
                started = True
                continue
            if not started:
                writer.start(profile=profile, library=library)
                started = True
            if isinstance(record, Schema):
                schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, Channel):
                channel_ids[record.id] = writer.register_channel(record.topic, record.message_encoding,
                                                                 schema_ids.get(record.schema_id, 0),
                                                                 dict(record.metadata))
            elif isinstance(record, Message):
                if record.channel_id not in channel_ids:
                    raise McapLogError(f"{path}: message on channel {record.channel_id}, which no channel record defines")
                writer.add_message(channel_ids[record.channel_id], log_time=record.log_time, data=record.data,
                                   publish_time=record.publish_time, sequence=record.sequence)
                count += 1
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, dict(record.metadata))
            elif isinstance(record, Attachment):
                writer.add_attachment(create_time=record.create_time, log_time=record.log_time, name=record.name,
                                      media_type=record.media_type, data=record.data)
        if not started:
            writer.start(profile=profile, library=library)
        for name, values in (metadata or {}).items():
            writer.add_metadata(name, {str(k): str(v) for k, v in values.items()})
        writer.finish()
        f.flush()
        os.fsync(f.fileno())
    os.replace(temp, path)
    return RecoveryReport(path, True, count, len(data), path.stat().st_size)
