"""MCAP records, framed and parsed by hand with every length checked against the record it is
in (so no length field, however absurd, allocates more than the file holds): the opcodes,
the fields of each record, a chunk decompressed (bounded by the size it declares) and its
CRC checked. tools/log/recover.py says why the reading of a damaged log needs this."""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema, Statistics

from agent.errors import FormationError

MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK = 1 << 30  # [bytes] a chunk claiming more uncompressed data than this is corrupt

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 7, 8, 9, 10
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 11, 12, 13, 14, 15
NAMES = {1: "Header", 2: "Footer", 3: "Schema", 4: "Channel", 5: "Message", 6: "Chunk",
         7: "MessageIndex", 8: "ChunkIndex", 9: "Attachment", 10: "AttachmentIndex",
         11: "Statistics", 12: "Metadata", 13: "MetadataIndex", 14: "SummaryOffset",
         15: "DataEnd"}
FOOTER_LEN = 9 + 20
DATA_END_HEAD = struct.pack("<BQ", OP_DATA_END, 4)
U16, U32, U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
HEAD = struct.Struct("<BQ")
MSG_HEAD = struct.Struct("<HIQQ")


class LogError(FormationError, ValueError):
    """A file that is not a readable log (not MCAP, not there), a log that holds nothing
    usable, or a rewrite that cannot be done; str() is one line. tools.log.reader.LogError is this
    class."""


class Corrupt(Exception):
    """A record that does not parse; str() says why."""


def plural(count: int, what: str) -> str:
    return f"{count} {what}{'' if count == 1 else 's'}"


def op_name(op: int) -> str:
    return NAMES.get(op, f"opcode 0x{op:02x}")


# --- bounded field parsing ------------------------------------------------------------------


class Fields:
    """The fields of one record's content, every read checked against its end."""

    __slots__ = ("b", "p", "end")

    def __init__(self, b: bytes, p: int = 0, end: int | None = None) -> None:
        self.b, self.p, self.end = b, p, len(b) if end is None else end

    def take(self, n: int) -> bytes:
        if n > self.end - self.p:
            raise Corrupt(f"a field of {n} bytes where {self.end - self.p} are left")
        v = self.b[self.p:self.p + n]
        self.p += n
        return v

    def _num(self, s: struct.Struct) -> int:
        if s.size > self.end - self.p:
            raise Corrupt(f"a field of {s.size} bytes where {self.end - self.p} are left")
        (v,) = s.unpack_from(self.b, self.p)
        self.p += s.size
        return v

    def u16(self) -> int:
        return self._num(U16)

    def u32(self) -> int:
        return self._num(U32)

    def u64(self) -> int:
        return self._num(U64)

    def string(self) -> str:
        try:
            return self.take(self.u32()).decode("utf-8")
        except UnicodeDecodeError:
            raise Corrupt("a string that is not UTF-8") from None

    def strmap(self) -> dict[str, str]:
        n = self.u32()
        if n > self.end - self.p:
            raise Corrupt(f"a map of {n} bytes where {self.end - self.p} are left")
        sub, out = Fields(self.b, self.p, self.p + n), {}
        while sub.p < sub.end:
            k = sub.string()
            out[k] = sub.string()
        self.p = sub.end
        return out


def parse(op: int, body: bytes):
    """One record's content as an mcap.records object (or a tuple for the few we need raw)."""
    f = Fields(body)
    if op == OP_HEADER:
        return Header(profile=f.string(), library=f.string())
    if op == OP_FOOTER:
        return (f.u64(), f.u64(), f.u32())
    if op == OP_SCHEMA:
        sid, name, enc = f.u16(), f.string(), f.string()
        if sid == 0:
            raise Corrupt("schema id 0")
        return Schema(id=sid, name=name, encoding=enc, data=f.take(f.u32()))
    if op == OP_CHANNEL:
        cid, sid, topic, enc = f.u16(), f.u16(), f.string(), f.string()
        return Channel(id=cid, schema_id=sid, topic=topic, message_encoding=enc,
                       metadata=f.strmap())
    if op == OP_MESSAGE:
        if len(body) < MSG_HEAD.size:
            raise Corrupt(f"a message of {len(body)} bytes")
        cid, seq, log_time, pub = MSG_HEAD.unpack_from(body, 0)
        return Message(channel_id=cid, sequence=seq, log_time=log_time, publish_time=pub,
                       data=body[MSG_HEAD.size:])
    if op == OP_METADATA:
        return Metadata(name=f.string(), metadata=f.strmap())
    if op == OP_ATTACHMENT:
        log_time, create_time, name, media = f.u64(), f.u64(), f.string(), f.string()
        data = f.take(f.u64())
        end = f.p
        crc = f.u32()
        if crc and crc != zlib.crc32(body[:end]):
            raise Corrupt("CRC mismatch")
        return Attachment(log_time=log_time, create_time=create_time, name=name,
                          media_type=media, data=data)
    if op == OP_STATISTICS:
        st = Statistics(message_count=f.u64(), schema_count=f.u16(), channel_count=f.u32(),
                        attachment_count=f.u32(), metadata_count=f.u32(), chunk_count=f.u32(),
                        message_start_time=f.u64(), message_end_time=f.u64(),
                        channel_message_counts={})
        n = f.u32()
        if n % 10:
            raise Corrupt("channel message counts of a length not a multiple of 10")
        for _ in range(n // 10):
            cid = f.u16()
            st.channel_message_counts[cid] = f.u64()
        return st
    if op == OP_CHUNK_INDEX:  # (offset, length) of the chunk; the rest is rebuilt on rewrite
        f.take(16)  # its message start and end times
        return (f.u64(), f.u64())
    if op in (OP_METADATA_INDEX, OP_ATTACHMENT_INDEX):  # (offset, length)
        return (f.u64(), f.u64())
    return None


# --- chunks ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class ChunkRef:
    """A chunk that decompressed and passed its CRC."""

    offset: int  # of its record
    length: int  # of its record, header included
    start_time: int  # the first and last log times of its messages (read from them: the
    end_time: int  # chunk's own header fields are not covered by its CRC)
    counts: dict[int, int] = field(default_factory=dict, compare=False)  # channel id -> n

    @property
    def messages(self) -> int:
        return sum(self.counts.values())


def chunk_fields(body: bytes) -> tuple[int, int, int, int, str, bytes]:
    """start time, end time, uncompressed size, CRC, compression, data."""
    f = Fields(body)
    start, end, usize, crc = f.u64(), f.u64(), f.u64(), f.u32()
    comp = f.string()
    return start, end, usize, crc, comp, f.take(f.u64())


def decompress(comp: str, data: bytes, size: int) -> bytes:
    if size > MAX_CHUNK:
        raise Corrupt(f"it claims {size} bytes uncompressed")
    if comp == "":
        out = data
    elif comp == "zstd":
        try:
            import zstandard
        except ImportError:
            raise Corrupt("zstd compressed, and zstandard is not installed") from None
        parts, got = [], 0
        try:
            with zstandard.ZstdDecompressor().stream_reader(
                    io.BytesIO(data), read_across_frames=True) as r:
                while got <= size:
                    b = r.read(min(size + 1 - got, 1 << 22))
                    if not b:
                        break
                    parts.append(b)
                    got += len(b)
        except zstandard.ZstdError as exc:
            raise Corrupt(f"zstd: {exc}") from None
        out = b"".join(parts)
    elif comp == "lz4":
        try:
            import lz4.frame
        except ImportError:
            raise Corrupt("lz4 compressed, and lz4 is not installed") from None
        try:
            out = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=size + 1)
        except RuntimeError as exc:
            raise Corrupt(f"lz4: {exc}") from None
    else:
        raise Corrupt(f"unknown compression {comp[:20]!r}")
    if len(out) != size:
        raise Corrupt(f"it decompresses to {len(out)} bytes, not the {size} it declares")
    return out


def chunk_records(body: bytes, only: set[int] | None = None, ids: bool = False
                   ) -> Iterator[tuple[int, Any]]:
    """(opcode, record) of the Schema, Channel and Message records of a chunk (its content
    ``body``), once it has decompressed and passed its CRC; Corrupt if anything does not
    hold. Messages: only those on the channel ids ``only`` (all if None); with ``ids``,
    (channel id, log time) of each instead of the message."""
    _start, _end, usize, crc, comp, data = chunk_fields(body)
    raw = decompress(comp, data, usize)
    if crc and zlib.crc32(raw) != crc:
        raise Corrupt("CRC mismatch")
    p, n = 0, len(raw)
    while p < n:
        if n - p < 9:
            raise Corrupt(f"a record header cut at byte {p} of {n} inside it")
        op, length = HEAD.unpack_from(raw, p)
        if length > n - p - 9:
            raise Corrupt(f"a {op_name(op)} record of {length} bytes at byte {p} overruns it")
        if op == OP_MESSAGE:
            if length < MSG_HEAD.size:
                raise Corrupt(f"a message of {length} bytes at byte {p}")
            (cid,) = U16.unpack_from(raw, p + 9)
            if ids:
                yield op, (cid, U64.unpack_from(raw, p + 9 + 6)[0])
            elif only is None or cid in only:
                yield op, parse(op, raw[p + 9:p + 9 + length])
        elif op in (OP_SCHEMA, OP_CHANNEL):
            yield op, parse(op, raw[p + 9:p + 9 + length])
        p += 9 + length
