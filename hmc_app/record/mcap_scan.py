"""One pass over an episode file, tolerant of a cut-off tail: the records of every complete
chunk, the metadata, and what was wrong with the rest (`read_episode` and
`check_recording` both start here)."""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, get_chunk_data_stream

from hmc_app.record import schema as S
from hmc_app.record.episode_meta import RecordingError

__all__ = ["McapScan", "scan_file", "validate_scan", "READ_ERRORS"]

_MAGIC = b"\x89MCAP0\r\n"
_READABLE = tuple(str(v) for v in S.READABLE_VERSIONS)
_READABLE_TEXT = " and ".join(_READABLE)
#: What a damaged file can raise while it is read; each becomes a `RecordingError`.
READ_ERRORS = (
    McapError,
    struct.error,
    ValueError,
    OverflowError,
    EOFError,
    MemoryError,
    zlib.error,
    zstandard.ZstdError,  # a damaged zstd chunk the decoder notices before its CRC is checked
    UnicodeDecodeError,
)


@dataclass
class McapScan:
    """What one pass over a file found (records by id, metadata by name, chunk counts)."""

    path: Path
    size: int
    profile: str = ""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: dict[int, list[Message]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    chunks: int = 0
    footer: bool = False
    data_end: bool = False
    truncated: bool = False
    bad_chunks: int = 0
    problem: str = ""
    good_bytes: int = 0


def scan_file(path: str | Path) -> McapScan:
    p = Path(path)
    if not p.exists():
        raise RecordingError(f"{p}: no such file")
    if not p.is_file():
        raise RecordingError(f"{p}: not a file")
    size = p.stat().st_size
    if size == 0:
        raise RecordingError(f"{p}: empty file, not an MCAP recording")
    out = McapScan(p, size)
    try:
        f = open(p, "rb")
    except OSError as exc:
        raise RecordingError(f"{p}: cannot open: {exc.strerror or exc}") from None
    with f:
        if f.read(8) != _MAGIC:
            raise RecordingError(f"{p}: not an MCAP file (it does not start with the MCAP magic bytes)")
        f.seek(0)
        records: Iterator = StreamReader(f, emit_chunks=True, record_size_limit=size).records
        while True:
            try:
                rec = next(records)
            except StopIteration:
                break
            except READ_ERRORS as exc:
                out.truncated = True
                out.problem = (
                    f"the file ends inside a record after byte {out.good_bytes} of {size} ({type(exc).__name__})"
                )
                break
            out.good_bytes = f.tell()
            if isinstance(rec, Header):
                out.profile = rec.profile
            elif isinstance(rec, Chunk):
                try:
                    inner = _chunk_records(rec)
                except READ_ERRORS:
                    out.bad_chunks += 1
                    continue
                out.chunks += 1
                for r in inner:
                    _take(out, r)
            elif isinstance(rec, Metadata):
                out.metadata[rec.name] = dict(rec.metadata)
            elif isinstance(rec, DataEnd):
                out.data_end = True
            elif isinstance(rec, Footer):
                out.footer = True
            else:
                _take(out, rec)
    if not out.footer and not out.truncated:
        out.truncated = True
        out.problem = "the file ends without the MCAP footer"
    return out


_RECORD_HEAD = struct.Struct("<BQ")  # opcode, content length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


def _chunk_records(chunk: Chunk) -> list:
    """The Schema, Channel and Message records of a chunk, as `breakup_chunk` gives them:
    the library decompresses the chunk and checks its CRC, and reads the schemas and
    channels; the messages, nearly all of a chunk's records, are cut from the bytes here
    (the library's reader costs some 20 us a message, 2700 messages per robot-second)."""
    stream, length = get_chunk_data_stream(chunk, validate_crc=True)
    data = stream.read(length)
    if len(data) != length:
        raise EOFError("the chunk's records are shorter than its uncompressed size")
    view = memoryview(data)
    out: list = []
    pos = 0
    while pos < length:
        opcode, size = _RECORD_HEAD.unpack_from(data, pos)
        start, pos = pos + _RECORD_HEAD.size, pos + _RECORD_HEAD.size + size
        if pos > length:
            raise EOFError("a record runs past the end of its chunk")
        if opcode == Opcode.MESSAGE:
            channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(data, start)
            payload = bytes(view[start + _MESSAGE_HEAD.size : pos])
            out.append(
                Message(
                    channel_id=channel_id, log_time=log_time, data=payload, publish_time=publish_time, sequence=sequence
                )
            )
        elif opcode in (Opcode.CHANNEL, Opcode.SCHEMA):
            record = (Channel if opcode == Opcode.CHANNEL else Schema).read(ReadDataStream(io.BytesIO(data[start:pos])))
            out.append(record)
    return out


def _take(out: McapScan, r) -> None:
    if isinstance(r, Schema):
        out.schemas[r.id] = r
    elif isinstance(r, Channel):
        out.channels[r.id] = r
        out.messages.setdefault(r.id, [])
    elif isinstance(r, Message):
        out.messages.setdefault(r.channel_id, []).append(r)


def validate_scan(scan: McapScan) -> dict[str, str]:
    p = scan.path
    meta = scan.metadata.get(S.EPISODE_METADATA)
    if meta is None:
        raise RecordingError(f"{p}: not an hmc episode recording (no {S.EPISODE_METADATA!r} metadata record)")
    version = meta.get("schema_version", "")
    if version not in _READABLE:
        raise RecordingError(f"{p}: unknown schema version {version!r} (this hmc_app reads versions {_READABLE_TEXT})")
    for ch in scan.channels.values():
        v = ch.metadata.get("schema_version")
        if ch.topic in S.CHANNELS and v is not None and v != version:
            raise RecordingError(
                f"{p}: channel {ch.topic} has schema version {v!r}, the episode {version!r} "
                f"(this hmc_app reads versions {_READABLE_TEXT})"
            )
    if scan.chunks == 0 and not scan.channels:
        why = f": {scan.problem}" if scan.problem else ""
        raise RecordingError(f"{p}: no complete chunk could be recovered, the recording holds no data{why}")
    topics = {ch.topic for ch in scan.channels.values()}
    missing = [t for t in S.REQUIRED_CHANNELS if t not in topics]
    if missing:
        raise RecordingError(f"{p}: missing required channel{'s' if len(missing) > 1 else ''} {', '.join(missing)}")
    return meta
