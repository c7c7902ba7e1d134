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

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import get_chunk_data_stream
from numba import njit

from hmc_app.record import schema as S
from hmc_app.record.episode_meta import RecordingError

__all__ = ["McapScan", "ChannelMessages", "scan_file", "validate_scan", "READ_ERRORS"]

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
class ChannelMessages:
    """One channel's messages in file order: log times [ns] and payloads."""

    log_time: list[int] = field(default_factory=list)
    data: list[bytes] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.data)


@dataclass
class McapScan:
    """What one pass over a file found (records by id, metadata by name, chunk counts)."""

    path: Path
    size: int
    profile: str = ""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: dict[int, ChannelMessages] = field(default_factory=dict)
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
        records = _file_records(f, size)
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
                    inner, messages = _chunk_records(rec)
                except READ_ERRORS:
                    out.bad_chunks += 1
                    continue
                out.chunks += 1
                for r in inner:
                    _take(out, r)
                for cid, m in messages.items():
                    kept = out.messages.setdefault(cid, ChannelMessages())
                    kept.log_time += m.log_time
                    kept.data += m.data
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


_RECORD_HEAD = 9  # opcode (1 byte), content length (uint64)
_HEAD = struct.Struct("<BQ")
#: Records a scan passes over unread: indexes and statistics (the library's reader decodes
#: every message index entry in Python, which costs more than the messages themselves).
_SKIPPED = frozenset(
    {
        Opcode.MESSAGE_INDEX,
        Opcode.CHUNK_INDEX,
        Opcode.ATTACHMENT,
        Opcode.ATTACHMENT_INDEX,
        Opcode.METADATA_INDEX,
        Opcode.STATISTICS,
        Opcode.SUMMARY_OFFSET,
    }
)
_KINDS = {
    Opcode.HEADER: Header,
    Opcode.FOOTER: Footer,
    Opcode.SCHEMA: Schema,
    Opcode.CHANNEL: Channel,
    Opcode.CHUNK: Chunk,
    Opcode.METADATA: Metadata,
    Opcode.DATA_END: DataEnd,
}


def _file_records(f, size: int) -> Iterator:
    """The top-level records after the magic, each parsed by the library's record class, up
    to the footer; raises EOFError when the file ends inside a record. Messages outside
    chunks come as `Message`; unknown records are skipped, as the MCAP format asks."""
    while True:
        head = f.read(_RECORD_HEAD)
        if not head:
            return
        if len(head) < _RECORD_HEAD:
            raise EOFError("the file ends inside a record's header")
        opcode, length = _HEAD.unpack(head)
        if length > size:
            raise EOFError(f"a record claims {length} bytes, more than the file holds")
        if opcode in _SKIPPED:
            f.seek(length, io.SEEK_CUR)
            if f.tell() > size:
                raise EOFError("the file ends inside an index record")
            continue
        content = f.read(length)
        if len(content) < length:
            raise EOFError("the file ends inside a record")
        stream = ReadDataStream(io.BytesIO(content))
        if opcode == Opcode.MESSAGE:
            yield Message.read(stream, length)
        elif opcode in _KINDS:
            yield _KINDS[opcode].read(stream)
        if opcode == Opcode.FOOTER:
            return


_MESSAGE_HEAD = 22  # channel id (uint16), sequence (uint32), log time, publish time (uint64)


@njit(cache=True)
def _uint(buf, at, size):
    v = 0
    for k in range(size):
        v |= np.int64(buf[at + k]) << (8 * k)
    return v


@njit(cache=True)
def _index_records(buf, message_opcode):
    """The records of a chunk's bytes: opcode, content start and end, and for messages the
    channel id and log time (-1 for other records); ok False when a record runs past the
    end. Two passes: count, then fill."""
    length = len(buf)
    count, pos = 0, 0
    while pos + _RECORD_HEAD <= length:
        pos += _RECORD_HEAD + _uint(buf, pos + 1, 8)
        count += 1
    ok = pos == length
    opcode = np.empty(count, np.uint8)
    start = np.empty(count, np.int64)
    end = np.empty(count, np.int64)
    channel = np.full(count, -1, np.int64)
    log_time = np.full(count, -1, np.int64)
    pos = 0
    for i in range(count):
        size = _uint(buf, pos + 1, 8)
        opcode[i], start[i], end[i] = buf[pos], pos + _RECORD_HEAD, pos + _RECORD_HEAD + size
        if end[i] > length or (buf[pos] == message_opcode and size < _MESSAGE_HEAD):
            return opcode[:i], start[:i], end[:i], channel[:i], log_time[:i], False
        if buf[pos] == message_opcode:
            channel[i] = _uint(buf, start[i], 2)
            log_time[i] = _uint(buf, start[i] + 6, 8)
        pos = end[i]
    return opcode, start, end, channel, log_time, ok


def _chunk_records(chunk: Chunk) -> tuple[list, dict[int, ChannelMessages]]:
    """The Schema and Channel records of a chunk and its messages by channel. The library
    decompresses the chunk and checks its CRC and reads the schemas and channels; the
    messages, nearly all of a chunk's records, are indexed by one compiled pass over the
    bytes (the library's reader costs some 20 us a message, 2700 messages per
    robot-second)."""
    stream, length = get_chunk_data_stream(chunk, validate_crc=True)
    data = stream.read(length)
    if len(data) != length:
        raise EOFError("the chunk's records are shorter than its uncompressed size")
    opcode, start, end, channel, log_time, ok = _index_records(np.frombuffer(data, np.uint8), int(Opcode.MESSAGE))
    if not ok:
        raise EOFError("a record runs past the end of its chunk")
    records: list = []
    for i in np.flatnonzero((opcode == Opcode.CHANNEL) | (opcode == Opcode.SCHEMA)).tolist():
        kind = Channel if opcode[i] == Opcode.CHANNEL else Schema
        records.append(kind.read(ReadDataStream(io.BytesIO(data[start[i] : end[i]]))))
    messages: dict[int, ChannelMessages] = {}
    is_message = opcode == Opcode.MESSAGE
    for cid in np.unique(channel[is_message]).tolist():
        sel = is_message & (channel == cid)
        first = (start[sel] + _MESSAGE_HEAD).tolist()
        messages[cid] = ChannelMessages(log_time[sel].tolist(), [data[a:b] for a, b in zip(first, end[sel].tolist())])
    return records, messages


def _take(out: McapScan, r) -> None:
    if isinstance(r, Schema):
        out.schemas[r.id] = r
    elif isinstance(r, Channel):
        out.channels[r.id] = r
        out.messages.setdefault(r.id, ChannelMessages())
    elif isinstance(r, Message):  # a message outside any chunk
        kept = out.messages.setdefault(r.channel_id, ChannelMessages())
        kept.log_time.append(r.log_time)
        kept.data.append(r.data)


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
