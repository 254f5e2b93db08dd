"""Reading any formation-lab MCAP log, complete or not, and rewriting it as a complete one.

A log is an MCAP file (https://mcap.dev/spec): the magic, a Header record, then records each
framed as ``opcode (1 byte) | length (u64) | content``. tools/recorder.py writes the run's
Metadata and the scenario Attachment first, then one ZSTD Chunk per second of sim time (the
Schema, Channel and Message records inside it, with a CRC of the uncompressed bytes), each
followed by its MessageIndex records; ``close`` adds DataEnd, the summary section (schemas
and channels again, Statistics, ChunkIndex, AttachmentIndex, MetadataIndex, SummaryOffset),
the Footer and the closing magic. A recorder killed outright leaves the file as it was at its
last flush: every chunk before it whole, no summary and no footer.

``scan(path)`` reads what is there, with every length checked against the record it is in
and the file it is in (so no length field, however absurd, allocates more than the file
holds) and every CRC checked:

- *indexed*, when the footer, the summary (its CRC) and the statistics agree: the chunks,
  metadata and attachments are found from their indexes;
- otherwise a *forward stream* read of the records from the start, which stops cleanly at the
  first record the file ends inside (the tail of a killed recorder). A chunk whose framing is
  consistent but whose content does not decompress or fails its CRC is skipped and reading
  goes on at the next record boundary; a record whose framing is broken (an opcode that does
  not exist, a length beyond the file, fields that do not add up) makes the reader look
  forward for the next chunk or attachment whose framing is consistent and whose CRC holds
  (or for the DataEnd record), and stop if there is none. After DataEnd it reads on through
  the summary (its schemas, channels and statistics) as far as the file goes.

Every chunk is decompressed (bounded by the size it declares, itself at most MAX_CHUNK) and
CRC-checked before it counts; a chunk cut by the end of the file is not used (its CRC cannot
be checked). A chunk's time range is taken from its messages, not from its header (which no
CRC covers). Metadata records have no CRC in MCAP: they are only checked to parse. What was
recovered, and what was not and why, is in the ``Recovery`` it returns, which also gives the
header, metadata, schemas, channels, attachments and messages (``iter_messages``: in file
order, or in log-time order with ties in file order, exactly as mcap's indexed reader orders
them). A file that is not MCAP at all raises ``LogError`` (one line).

``rewrite(recovery, out)`` writes every recovered record as a complete, indexed MCAP (summary,
chunk and message indexes, statistics; one chunk per original chunk), behind ``formation
recover LOG --out FIXED.mcap``.

The last section holds what is particular to formation-lab: the run's contiguous steps, a
trajectory cut to them, and the lines that say what a partial log holds.
"""

from __future__ import annotations

import contextlib
import heapq
import io
import json
import os
import secrets
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema, Statistics

from agent.errors import FormationError

MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK = 1 << 30  # [bytes] a chunk claiming more uncompressed data than this is corrupt
RECOVERY_META = "formation-lab-recovery"  # metadata record added by rewrite()

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 7, 8, 9, 10
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 11, 12, 13, 14, 15
NAMES = {1: "Header", 2: "Footer", 3: "Schema", 4: "Channel", 5: "Message", 6: "Chunk",
         7: "MessageIndex", 8: "ChunkIndex", 9: "Attachment", 10: "AttachmentIndex",
         11: "Statistics", 12: "Metadata", 13: "MetadataIndex", 14: "SummaryOffset",
         15: "DataEnd"}
FOOTER_LEN = 9 + 20
DATA_END_HEAD = struct.pack("<BQ", OP_DATA_END, 4)
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_HEAD = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<HIQQ")


class LogError(FormationError, ValueError):
    """A file that is not a readable log (not MCAP, not there), a log that holds nothing
    usable, or a rewrite that cannot be done; str() is one line. tools.logread.LogError is this
    class."""


class _Corrupt(Exception):
    """A record that does not parse; str() says why."""


def _n(count: int, what: str) -> str:
    return f"{count} {what}{'' if count == 1 else 's'}"


def _name(op: int) -> str:
    return NAMES.get(op, f"opcode 0x{op:02x}")


# --- bounded field parsing ------------------------------------------------------------------


class _Fields:
    """The fields of one record's content, every read checked against its end."""

    __slots__ = ("b", "p", "end")

    def __init__(self, b: bytes, p: int = 0, end: int | None = None) -> None:
        self.b, self.p, self.end = b, p, len(b) if end is None else end

    def take(self, n: int) -> bytes:
        if n > self.end - self.p:
            raise _Corrupt(f"a field of {n} bytes where {self.end - self.p} are left")
        v = self.b[self.p:self.p + n]
        self.p += n
        return v

    def _num(self, s: struct.Struct) -> int:
        if s.size > self.end - self.p:
            raise _Corrupt(f"a field of {s.size} bytes where {self.end - self.p} are left")
        (v,) = s.unpack_from(self.b, self.p)
        self.p += s.size
        return v

    def u16(self) -> int:
        return self._num(_U16)

    def u32(self) -> int:
        return self._num(_U32)

    def u64(self) -> int:
        return self._num(_U64)

    def string(self) -> str:
        try:
            return self.take(self.u32()).decode("utf-8")
        except UnicodeDecodeError:
            raise _Corrupt("a string that is not UTF-8") from None

    def strmap(self) -> dict[str, str]:
        n = self.u32()
        if n > self.end - self.p:
            raise _Corrupt(f"a map of {n} bytes where {self.end - self.p} are left")
        sub, out = _Fields(self.b, self.p, self.p + n), {}
        while sub.p < sub.end:
            k = sub.string()
            out[k] = sub.string()
        self.p = sub.end
        return out


def _parse(op: int, body: bytes):
    """One record's content as an mcap.records object (or a tuple for the few we need raw)."""
    f = _Fields(body)
    if op == OP_HEADER:
        return Header(profile=f.string(), library=f.string())
    if op == OP_FOOTER:
        return (f.u64(), f.u64(), f.u32())
    if op == OP_SCHEMA:
        sid, name, enc = f.u16(), f.string(), f.string()
        if sid == 0:
            raise _Corrupt("schema id 0")
        return Schema(id=sid, name=name, encoding=enc, data=f.take(f.u32()))
    if op == OP_CHANNEL:
        cid, sid, topic, enc = f.u16(), f.u16(), f.string(), f.string()
        return Channel(id=cid, schema_id=sid, topic=topic, message_encoding=enc,
                       metadata=f.strmap())
    if op == OP_MESSAGE:
        if len(body) < _MSG_HEAD.size:
            raise _Corrupt(f"a message of {len(body)} bytes")
        cid, seq, log_time, pub = _MSG_HEAD.unpack_from(body, 0)
        return Message(channel_id=cid, sequence=seq, log_time=log_time, publish_time=pub,
                       data=body[_MSG_HEAD.size:])
    if op == OP_METADATA:
        return Metadata(name=f.string(), metadata=f.strmap())
    if op == OP_ATTACHMENT:
        log_time, create_time, name, media = f.u64(), f.u64(), f.string(), f.string()
        data = f.take(f.u64())
        end = f.p
        crc = f.u32()
        if crc and crc != zlib.crc32(body[:end]):
            raise _Corrupt("CRC mismatch")
        return Attachment(log_time=log_time, create_time=create_time, name=name,
                          media_type=media, data=data)
    if op == OP_STATISTICS:
        st = Statistics(message_count=f.u64(), schema_count=f.u16(), channel_count=f.u32(),
                        attachment_count=f.u32(), metadata_count=f.u32(), chunk_count=f.u32(),
                        message_start_time=f.u64(), message_end_time=f.u64(),
                        channel_message_counts={})
        n = f.u32()
        if n % 10:
            raise _Corrupt("channel message counts of a length not a multiple of 10")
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


def _chunk_fields(body: bytes) -> tuple[int, int, int, int, str, bytes]:
    """start time, end time, uncompressed size, CRC, compression, data."""
    f = _Fields(body)
    start, end, usize, crc = f.u64(), f.u64(), f.u64(), f.u32()
    comp = f.string()
    return start, end, usize, crc, comp, f.take(f.u64())


def _decompress(comp: str, data: bytes, size: int) -> bytes:
    if size > MAX_CHUNK:
        raise _Corrupt(f"it claims {size} bytes uncompressed")
    if comp == "":
        out = data
    elif comp == "zstd":
        try:
            import zstandard
        except ImportError:
            raise _Corrupt("zstd compressed, and zstandard is not installed") from None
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
            raise _Corrupt(f"zstd: {exc}") from None
        out = b"".join(parts)
    elif comp == "lz4":
        try:
            import lz4.frame
        except ImportError:
            raise _Corrupt("lz4 compressed, and lz4 is not installed") from None
        try:
            out = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=size + 1)
        except RuntimeError as exc:
            raise _Corrupt(f"lz4: {exc}") from None
    else:
        raise _Corrupt(f"unknown compression {comp[:20]!r}")
    if len(out) != size:
        raise _Corrupt(f"it decompresses to {len(out)} bytes, not the {size} it declares")
    return out


def _chunk_records(body: bytes, only: set[int] | None = None, ids: bool = False
                   ) -> Iterator[tuple[int, Any]]:
    """(opcode, record) of the Schema, Channel and Message records of a chunk (its content
    ``body``), once it has decompressed and passed its CRC; _Corrupt if anything does not
    hold. Messages: only those on the channel ids ``only`` (all if None); with ``ids``,
    (channel id, log time) of each instead of the message."""
    _start, _end, usize, crc, comp, data = _chunk_fields(body)
    raw = _decompress(comp, data, usize)
    if crc and zlib.crc32(raw) != crc:
        raise _Corrupt("CRC mismatch")
    p, n = 0, len(raw)
    while p < n:
        if n - p < 9:
            raise _Corrupt(f"a record header cut at byte {p} of {n} inside it")
        op, length = _HEAD.unpack_from(raw, p)
        if length > n - p - 9:
            raise _Corrupt(f"a {_name(op)} record of {length} bytes at byte {p} overruns it")
        if op == OP_MESSAGE:
            if length < _MSG_HEAD.size:
                raise _Corrupt(f"a message of {length} bytes at byte {p}")
            (cid,) = _U16.unpack_from(raw, p + 9)
            if ids:
                yield op, (cid, _U64.unpack_from(raw, p + 9 + 6)[0])
            elif only is None or cid in only:
                yield op, _parse(op, raw[p + 9:p + 9 + length])
        elif op in (OP_SCHEMA, OP_CHANNEL):
            yield op, _parse(op, raw[p + 9:p + 9 + length])
        p += 9 + length


# --- the recovery ---------------------------------------------------------------------------


@dataclass
class Recovery:
    """What a log holds that could be read, and what could not."""

    path: Path
    size: int
    method: str = "stream"  # "indexed" (footer, summary, statistics intact) or "stream"
    footer: bool = False  # the footer and the closing magic are there and parse
    header: Header | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: list[Metadata] = field(default_factory=list)
    attachments: list[Attachment] = field(default_factory=list)
    chunks: list[ChunkRef] = field(default_factory=list)
    loose: list[tuple[int, Message]] = field(default_factory=list)  # outside chunks
    messages: int = 0  # recovered messages on a known channel
    channel_counts: dict[int, int] = field(default_factory=dict)  # of those, by channel id
    orphans: int = 0  # messages whose channel record was lost
    skipped_chunks: int = 0  # corrupt chunks left out
    cut_chunk: bool = False  # the file ends inside a chunk
    statistics: Statistics | None = None  # from the summary, when it was read
    problems: list[str] = field(default_factory=list)
    read_to: int = 0  # the byte where reading stopped

    @property
    def complete(self) -> bool:
        """The file is whole: footer and summary intact, nothing corrupt, nothing missing."""
        return self.footer and not self.problems

    @property
    def expected_messages(self) -> int | None:
        return self.statistics.message_count if self.statistics is not None else None

    @property
    def end_time(self) -> float | None:
        """The last log time of a recovered message, in seconds."""
        ends = [c.end_time for c in self.chunks] + [m.log_time for _, m in self.loose]
        return max(ends) / 1e9 if ends else None

    def topic_count(self, prefixes: tuple[str, ...]) -> int:
        """How many recovered messages are on topics that begin with one of ``prefixes``."""
        return sum(n for cid, n in self.channel_counts.items()
                   if self.channels[cid].topic.startswith(prefixes))

    def meta(self, name: str) -> dict[str, str] | None:
        """The first metadata record of that name, as a dict."""
        return next((dict(m.metadata) for m in self.metadata if m.name == name), None)

    def note(self, offset: int, what: str) -> None:
        self.problems.append(f"byte {offset}: {what}")

    def describe(self) -> str:
        """One line: what was recovered, and the first thing that was wrong."""
        what = (f"{_n(self.messages, 'message')} in {_n(len(self.chunks), 'complete chunk')}"
                + (f" ({_n(self.skipped_chunks, 'corrupt chunk')} skipped)"
                   if self.skipped_chunks else ""))
        if self.expected_messages is not None and self.expected_messages != self.messages:
            what += f", of {self.expected_messages} in its statistics"
        if self.complete:
            return f"complete ({what})"
        return (f"{'incomplete' if not self.footer else 'damaged'}, read "
                f"{'by its index' if self.method == 'indexed' else 'front to back'}: {what}"
                + (f"; {self.problems[0]}" if self.problems else "")
                + (f" (and {_n(len(self.problems) - 1, 'more problem')})"
                   if len(self.problems) > 1 else ""))

    def as_dict(self) -> dict[str, Any]:
        return {"complete": self.complete, "method": self.method, "bytes": self.size,
                "read_to": self.read_to, "messages": self.messages,
                "expected_messages": self.expected_messages, "chunks": len(self.chunks),
                "skipped_chunks": self.skipped_chunks, "cut_chunk": self.cut_chunk,
                "orphan_messages": self.orphans, "metadata": len(self.metadata),
                "attachments": len(self.attachments), "channels": len(self.channels),
                "problems": list(self.problems)}

    # --- messages --------------------------------------------------------------------------

    def _resolve(self, m: Message) -> tuple[Schema | None, Channel, Message] | None:
        ch = self.channels.get(m.channel_id)
        if ch is None:
            return None
        return (self.schemas.get(ch.schema_id) if ch.schema_id else None), ch, m

    @contextlib.contextmanager
    def reading(self) -> Iterator[Reading]:
        """The file held open for the loops of a ``with`` block (closed at its end)."""
        try:
            f = open(self.path, "rb")  # noqa: SIM115
        except OSError as exc:
            raise LogError(f"{self.path}: cannot open: {exc.strerror}") from None
        with f:
            yield Reading(self, f)

    def iter_chunks(self, f: BinaryIO | None = None, only: set[int] | None = None
                    ) -> Iterator[list[Message]]:
        """The recovered messages (on a known channel; on the channel ids ``only``, if given)
        in file order, one list per chunk (and one for each run of messages outside chunks)."""
        if f is None:
            with self.reading() as r:
                yield from r.iter_chunks(only)
            return
        known = set(self.channels) if only is None else only & set(self.channels)
        items = sorted([(c.offset, c) for c in self.chunks]
                       + [(off, m) for off, m in self.loose], key=lambda x: x[0])
        loose: list[Message] = []  # messages outside chunks, one list for each run of them
        for _, item in items:
            if isinstance(item, Message):
                if item.channel_id in known:
                    loose.append(item)
                continue
            if loose:
                yield loose
                loose = []
            if known.intersection(item.counts):
                yield [m for m in self._load(f, item, known) if m.channel_id in known]
            elif only is None:
                yield []  # a chunk of messages on unknown channels only
        if loose:
            yield loose

    def _load(self, f: BinaryIO, c: ChunkRef, only: set[int] | None = None) -> list[Message]:
        f.seek(c.offset + 9)
        body = f.read(c.length - 9)
        try:
            return [r for op, r in _chunk_records(body, only) if op == OP_MESSAGE]
        except _Corrupt:
            return []  # the file changed since it was scanned

    def channel_ids(self, schema: str) -> set[int]:
        """The ids of the channels whose schema has that name."""
        return {cid for cid, c in self.channels.items()
                if c.schema_id in self.schemas and self.schemas[c.schema_id].name == schema}

    def iter_messages(self, log_time_order: bool = True, f: BinaryIO | None = None,
                      only: set[int] | None = None
                      ) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """(schema, channel, message) of every recovered message (on the channel ids ``only``,
        if given). In log-time order, ties go in file order (mcap's indexed reader does the
        same); otherwise in file order."""
        if f is None:
            with self.reading() as r:
                yield from r.iter_messages(log_time_order, only)
            return
        if not log_time_order:
            for msgs in self.iter_chunks(f, only):
                for m in msgs:
                    r = self._resolve(m)
                    if r is not None:
                        yield r
            return
        # A heap of chunks (keyed by their first log time) and of the messages of the chunks
        # already opened; a chunk is opened when its start time comes up. Keys never tie.
        heap: list[tuple[int, int, int, Any]] = []
        for c in self.chunks:
            if only is None or only.intersection(c.counts):
                heap.append((c.start_time, c.offset, -1, c))
        for off, m in self.loose:
            if only is None or m.channel_id in only:
                heap.append((m.log_time, off, 0, m))
        heapq.heapify(heap)
        while heap:
            _t, off, _i, item = heapq.heappop(heap)
            if isinstance(item, ChunkRef):
                for i, m in enumerate(self._load(f, item, only)):
                    heapq.heappush(heap, (m.log_time, off, i, m))
                continue
            r = self._resolve(item)
            if r is not None:
                yield r


@dataclass
class Reading:
    """A recovery with its file open: ``with rec.reading() as r: for ... in r.iter_messages()``."""

    rec: Recovery
    f: BinaryIO

    def iter_messages(self, log_time_order: bool = True, only: set[int] | None = None
                      ) -> Iterator[tuple[Schema | None, Channel, Message]]:
        return self.rec.iter_messages(log_time_order, self.f, only)

    def iter_chunks(self, only: set[int] | None = None) -> Iterator[list[Message]]:
        return self.rec.iter_chunks(self.f, only)


class _Scanner:
    def __init__(self, path: Path, f, size: int) -> None:
        self.f, self.size = f, size
        self.rec = Recovery(path=path, size=size)

    def read_at(self, offset: int, n: int) -> bytes:
        n = max(0, min(n, self.size - offset))
        self.f.seek(offset)
        return self.f.read(n)

    # --- records ---------------------------------------------------------------------------

    def add_schema(self, s: Schema) -> None:
        self.rec.schemas.setdefault(s.id, s)

    def add_channel(self, c: Channel) -> None:
        self.rec.channels.setdefault(c.id, c)

    def tally(self) -> None:
        """Count the messages on a known channel (a channel may be defined after a message
        that uses it, in the summary) and those whose channel is nowhere."""
        rec = self.rec
        counts: dict[int, int] = {}
        for c in rec.chunks:
            for cid, n in c.counts.items():
                counts[cid] = counts.get(cid, 0) + n
        for _, m in rec.loose:
            counts[m.channel_id] = counts.get(m.channel_id, 0) + 1
        rec.channel_counts = {cid: n for cid, n in counts.items() if cid in rec.channels}
        rec.messages = sum(rec.channel_counts.values())
        rec.orphans = sum(counts.values()) - rec.messages

    def chunk(self, offset: int, body: bytes) -> ChunkRef:
        """Check a chunk (decompress, CRC, records); _Corrupt if it does not hold."""
        schemas, channels, counts, times = [], [], {}, []
        for op, r in _chunk_records(body, ids=True):
            if op == OP_SCHEMA:
                schemas.append(r)
            elif op == OP_CHANNEL:
                channels.append(r)
            else:
                counts[r[0]] = counts.get(r[0], 0) + 1
                times.append(r[1])
        for s in schemas:
            self.add_schema(s)
        for c in channels:
            self.add_channel(c)
        return ChunkRef(offset=offset, length=9 + len(body), start_time=min(times, default=0),
                        end_time=max(times, default=0), counts=counts)

    def record(self, offset: int, op: int, body: bytes) -> bool:
        """Take one framed record; False if it is corrupt."""
        rec = self.rec
        try:
            if op == OP_CHUNK:
                rec.chunks.append(self.chunk(offset, body))
                return True
            r = _parse(op, body)
        except _Corrupt as exc:
            if op == OP_CHUNK:
                rec.skipped_chunks += 1
            rec.note(offset, f"corrupt {_name(op)} record ({exc}); skipped")
            return False
        if op == OP_HEADER:
            rec.header = rec.header or r
        elif op == OP_SCHEMA:
            self.add_schema(r)
        elif op == OP_CHANNEL:
            self.add_channel(r)
        elif op == OP_MESSAGE:
            rec.loose.append((offset, r))
        elif op == OP_METADATA:
            rec.metadata.append(r)
        elif op == OP_ATTACHMENT:
            rec.attachments.append(r)
        elif op == OP_STATISTICS:
            rec.statistics = r
        return True

    # --- indexed reading -------------------------------------------------------------------

    def summary(self) -> dict[int, list] | None:
        """The summary section's records by opcode, if the footer and the summary are intact
        (else None, with nothing noted: the stream read says what is wrong)."""
        size = self.size
        if size < 8 + FOOTER_LEN + 8 or self.read_at(size - 8, 8) != MAGIC:
            return None
        foot = self.read_at(size - 8 - FOOTER_LEN, FOOTER_LEN)
        op, length = _HEAD.unpack_from(foot, 0)
        if op != OP_FOOTER or length != 20:
            return None
        start, offsets_start, crc = _parse(OP_FOOTER, foot[9:])
        footer_at = size - 8 - FOOTER_LEN
        if start == 0 or not 8 <= start <= footer_at:
            return None
        data = self.read_at(start, footer_at - start)
        if crc and zlib.crc32(foot[:9 + 16], zlib.crc32(data)) != crc:
            return None
        out: dict[int, list] = {}
        p = 0
        try:
            while p < len(data):
                if len(data) - p < 9:
                    return None
                op, length = _HEAD.unpack_from(data, p)
                if length > len(data) - p - 9:
                    return None
                out.setdefault(op, []).append(_parse(op, data[p + 9:p + 9 + length]))
                p += 9 + length
        except _Corrupt:
            return None
        return out

    def indexed(self) -> bool:
        s = self.summary()
        if s is None or len(s.get(OP_STATISTICS, [])) != 1:
            return False
        st = s[OP_STATISTICS][0]
        chunks, metas, atts = (s.get(OP_CHUNK_INDEX, []), s.get(OP_METADATA_INDEX, []),
                               s.get(OP_ATTACHMENT_INDEX, []))
        if (st.chunk_count != len(chunks) or st.metadata_count != len(metas)
                or st.attachment_count != len(atts)
                or (st.chunk_count == 0 and st.message_count > 0)):
            return False  # indexes missing: only the stream read sees everything
        rec = self.rec
        rec.method, rec.footer, rec.statistics = "indexed", True, st
        for sc in s.get(OP_SCHEMA, []):
            self.add_schema(sc)
        for ch in s.get(OP_CHANNEL, []):
            self.add_channel(ch)
        self.framed(8, OP_HEADER)
        for offset, length, op in sorted({(o, n, OP_METADATA) for o, n in metas}
                                         | {(o, n, OP_ATTACHMENT) for o, n in atts}
                                         | {(o, n, OP_CHUNK) for o, n in chunks}):
            self.framed(offset, op, length)
        self.tally()
        if rec.messages != st.message_count:
            rec.note(self.size - 8 - FOOTER_LEN, f"the statistics count {st.message_count} "
                     f"messages; {rec.messages} were readable")
        rec.read_to = self.size
        return True

    def framed(self, offset: int, want: int, length: int | None = None) -> bool:
        """Read and take the record at ``offset``, which an index says is a ``want`` record
        (of that total length, if given); False, with a note, if it is not there whole."""
        head = self.read_at(offset, 9)
        op, n = _HEAD.unpack_from(head, 0) if len(head) == 9 else (0, 0)
        if op != want or (length is not None and n + 9 != length) \
                or n > self.size - offset - 9:
            self.rec.skipped_chunks += want == OP_CHUNK
            self.rec.note(offset, f"the {_name(want)} record an index points at is not there "
                          f"whole (a record ({_name(op)}) of {n} bytes"
                          + ("" if length is None else f" where the index says {length - 9}")
                          + "); skipped")
            return False
        return self.record(offset, op, self.read_at(offset + 9, n))

    # --- stream reading --------------------------------------------------------------------

    def stream(self) -> None:
        rec, size, p = self.rec, self.size, 8
        suspect = None  # where a record that did not parse began: resync from just after it
        while True:
            if p == size:
                rec.note(p, "the file ends here, with no footer")
                break
            if size - p < 9:
                rec.note(p, f"the file ends inside a record header ({size - p} of 9 bytes)")
                break
            op, length = _HEAD.unpack_from(self.read_at(p, 9), 0)
            valid = 1 <= op <= 15 or op >= 0x80
            fits = length <= size - p - 9
            if op == OP_FOOTER and fits:
                if length == 20 and p + 9 + 20 + 8 == size and self.read_at(size - 8, 8) == MAGIC:
                    rec.footer = True
                    p = size
                    break
                valid = False  # a footer anywhere else is not one
            if valid and fits:
                body = self.read_at(p + 9, length)
                span = _chunk_span(body) if op == OP_CHUNK else length
                if self.record(p, op, body):
                    suspect = None
                    if span is not None and span < length:
                        # a sound chunk in a record longer than its fields: trust the fields
                        rec.note(p, f"a Chunk record of {length} bytes whose fields end at "
                                 f"{span}; read on from there")
                        length = span
                elif not (op == OP_CHUNK and span == length):
                    suspect = p if suspect is None else suspect
                # a sound record, or one whose framing may hold (a chunk whose fields add up
                # to its length): go on after it; if what follows is not a record, the next
                # turn looks for one from just after ``suspect``
                p += 9 + length
                continue
            nxt = self.resync((p if suspect is None else suspect) + 1)
            if valid and nxt is None:
                # the file ends inside this record: the tail of a writer that was killed (or a
                # corrupt length; only a later sound chunk could tell, and there is none)
                rec.cut_chunk = op == OP_CHUNK
                rec.note(p, f"the file ends inside a {_name(op)} record "
                         f"({size - p - 9} of its {length} bytes)")
                break
            if op == OP_FOOTER:
                why = "a Footer record that does not end the file with the closing magic"
            elif valid:
                why = f"a record ({_name(op)}) whose length {length} runs past the end of the file"
            else:
                why = f"not a record (opcode 0x{op:02x})"
            rec.skipped_chunks += op == OP_CHUNK
            if nxt is None:
                rec.note(p, f"corrupt: {why}; nothing readable after it")
                break
            rec.note(p, f"corrupt: {why}; resumed at byte {nxt}")
            p, suspect = nxt, None
        rec.read_to = p
        self.tally()

    def resync(self, start: int) -> int | None:
        """The offset of the next chunk or attachment whose framing is consistent and whose
        CRC holds, or of the DataEnd record, from ``start`` on (None if there is none)."""
        window, pos = 1 << 20, start
        while pos < self.size:
            buf = self.read_at(pos, window + 64)
            jd = buf.find(DATA_END_HEAD, 0, window + len(DATA_END_HEAD) - 1)
            if jd >= window:
                jd = -1
            for j in sorted(_positions(buf, b"\x06", window) + _positions(buf, b"\x09", window)):
                if 0 <= jd < j:
                    break
                if (self._sound_chunk_at(pos + j) if buf[j] == OP_CHUNK
                        else self._sound_attachment_at(pos + j)):
                    return pos + j
            if jd >= 0:
                return pos + jd
            pos += window
        return None

    def _sound_attachment_at(self, at: int) -> bool:
        head = self.read_at(at, 9)
        if len(head) < 9:
            return False
        _, length = _HEAD.unpack_from(head, 0)
        if length < 32 or length > self.size - at - 9:
            return False
        body = self.read_at(at + 9, length)
        try:
            f = _Fields(body)
            f.take(16)
            f.take(f.u32())
            f.take(f.u32())
            f.take(f.u64())
            (crc,) = _U32.unpack_from(f.take(4))
        except _Corrupt:
            return False
        return f.p == length and crc != 0 and zlib.crc32(body[:-4]) == crc

    def _sound_chunk_at(self, at: int) -> bool:
        head = self.read_at(at, 9 + 40 + 8)
        if len(head) < 9 + 40:
            return False
        _, length = _HEAD.unpack_from(head, 0)
        if length < 40 or length > self.size - at - 9:
            return False
        (crc,) = _U32.unpack_from(head, 9 + 24)
        (clen,) = _U32.unpack_from(head, 9 + 28)
        if crc == 0 or clen > 8 or 9 + 40 + clen > len(head):
            return False
        comp = head[9 + 32:9 + 32 + clen]
        if comp not in (b"", b"zstd", b"lz4"):
            return False
        (n,) = _U64.unpack_from(head, 9 + 32 + clen)
        if n != length - 40 - clen:
            return False
        body = self.read_at(at + 9, length)
        try:
            for _ in _chunk_records(body):
                pass
        except _Corrupt:
            return False
        return True


def _positions(buf: bytes, byte: bytes, end: int) -> list[int]:
    out, i = [], buf.find(byte, 0, end)
    while i >= 0:
        out.append(i)
        i = buf.find(byte, i + 1, end)
    return out


def _chunk_span(body: bytes) -> int | None:
    """How many bytes of a Chunk record's content its fields take (None if they overrun)."""
    try:
        f = _Fields(body)
        f.take(28)
        f.take(f.u32())
        f.take(f.u64())
    except _Corrupt:
        return None
    return f.p


def scan(path: str | Path) -> Recovery:
    """Read what a log holds (see the module's docstring). LogError if the file cannot be
    opened or is not MCAP."""
    path = Path(path)
    try:
        f = open(path, "rb")  # noqa: SIM115
    except OSError as exc:
        raise LogError(f"{path}: cannot open: {exc.strerror}") from None
    with f:
        try:
            size = os.fstat(f.fileno()).st_size
            if f.read(8) != MAGIC:
                raise LogError(f"{path}: not an MCAP file (it does not begin with the MCAP "
                               "magic)")
            s = _Scanner(path, f, size)
            if not s.indexed():
                s.rec = Recovery(path=path, size=size)
                s.stream()
        except OSError as exc:
            raise LogError(f"{path}: cannot read: {exc.strerror or exc}") from None
    rec = s.rec
    if rec.orphans:
        rec.problems.append(f"{rec.orphans} messages on channels whose definition was lost")
    return rec


# --- rewriting ------------------------------------------------------------------------------


def rewrite(rec: Recovery, out: str | Path, *, overwrite: bool = False) -> dict[str, Any]:
    """Write what ``rec`` recovered to ``out`` as a complete, indexed MCAP (ZSTD chunks, one per
    recovered chunk; summary, indexes, statistics), with a '{RECOVERY_META}' metadata record
    saying where it came from. The file appears whole or not at all (written next to ``out``,
    then renamed). LogError if ``out`` exists (unless ``overwrite``) or cannot be written."""
    from mcap.reader import make_reader

    out = Path(out)
    if out.exists() and not overwrite:
        raise LogError(f"{out}: a file is already there; add --overwrite to replace it")
    if not rec.messages and not rec.metadata:
        raise LogError(f"{rec.path}: nothing to recover ({rec.describe()})")
    tmp = out.parent / f".{out.name}.{secrets.token_hex(4)}.tmp"
    try:  # the mode a log written by the recorder gets (0666 less the umask)
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    except OSError as exc:
        raise LogError(f"{out}: cannot write: {exc.strerror}") from None
    try:
        with os.fdopen(fd, "wb") as stream:
            counts = _write_recovered(rec, stream)
        with open(tmp, "rb") as f:  # it must open as an indexed MCAP, with every message
            summary = make_reader(f, validate_crcs=True).get_summary()
        if summary is None or summary.statistics.message_count != counts["messages"]:
            raise LogError(f"{out}: the rewritten file does not read back")  # pragma: no cover
        _put_in_place(tmp, out, overwrite)
    except OSError as exc:
        raise LogError(f"{out}: cannot write: {exc.strerror or exc}") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return {"path": str(out), **counts, "metadata": len(rec.metadata) + 1,
            "attachments": len(rec.attachments), "bytes": out.stat().st_size}


def _write_recovered(rec: Recovery, stream: BinaryIO) -> dict[str, int]:
    """Every recovered record into ``stream`` as a new MCAP; the counts written."""
    from mcap.writer import CompressionType, Writer

    w = Writer(stream, chunk_size=4 * 1024 * 1024, compression=CompressionType.ZSTD)
    h = rec.header
    w.start(profile=h.profile if h else "", library=h.library if h else "formation-lab")
    for m in rec.metadata:
        w.add_metadata(m.name, dict(m.metadata))
    w.add_metadata(RECOVERY_META, {
        "source": str(rec.path), "source_bytes": str(rec.size),
        "source_complete": json.dumps(rec.complete), "method": rec.method,
        "messages": str(rec.messages), "chunks": str(len(rec.chunks)),
        "problems": json.dumps(rec.problems)})
    for a in rec.attachments:
        w.add_attachment(create_time=a.create_time, log_time=a.log_time, name=a.name,
                         media_type=a.media_type, data=a.data)
    schema_ids = {sid: w.register_schema(name=s.name, encoding=s.encoding, data=s.data)
                  for sid, s in sorted(rec.schemas.items())}
    channel_ids = {cid: w.register_channel(
        topic=c.topic, message_encoding=c.message_encoding,
        schema_id=schema_ids.get(c.schema_id, 0), metadata=dict(c.metadata))
        for cid, c in sorted(rec.channels.items())}
    written = chunks = 0
    for msgs in rec.iter_chunks():
        for m in msgs:
            w.add_message(channel_id=channel_ids[m.channel_id], log_time=m.log_time,
                          data=m.data, publish_time=m.publish_time, sequence=m.sequence)
        written += len(msgs)
        if msgs:
            chunks += 1
            w.flush()  # keep the original chunk boundaries (a second of sim time)
    w.finish()
    stream.flush()
    os.fsync(stream.fileno())
    return {"messages": written, "chunks": chunks, "channels": len(channel_ids),
            "schemas": len(schema_ids)}


def _put_in_place(tmp: Path, out: Path, overwrite: bool) -> None:
    if overwrite:
        os.replace(tmp, out)
        return
    try:
        os.link(tmp, out)  # fails if someone made the file meanwhile
    except FileExistsError:
        raise LogError(f"{out}: a file is already there; add --overwrite to replace it") \
            from None
    os.unlink(tmp)


# --- formation-lab: steps, partial trajectories, the lines that say so ----------------------

STATE_SCHEMA = "formation.WorldState"


def state_steps(rec: Recovery) -> set[int]:
    """The steps whose world state the log holds."""
    steps = set()
    for _, _, m in rec.iter_messages(False, only=rec.channel_ids(STATE_SCHEMA)):
        try:
            steps.add(int(json.loads(m.data)["step"]))
        except (ValueError, KeyError, TypeError):
            continue
    return steps


def rows(rec: Recovery, steps: int) -> int:
    """How many steps a trajectory read from the log needs room for: ``steps``, or fewer when
    the log holds fewer world states (so a scenario in the metadata that claims an absurd
    duration allocates nothing absurd)."""
    states = sum(rec.channel_counts.get(cid, 0) for cid in rec.channel_ids(STATE_SCHEMA))
    return max(0, min(steps, states - 1))


@contextlib.contextmanager
def misfits(path: Path) -> Iterator[None]:
    """Messages that do not fit the scenario in the log's metadata (an agent it does not have,
    a field missing) end the reading with one line."""
    try:
        yield
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise LogError(f"{path}: a logged message does not fit the scenario in the log's "
                       f"metadata ({type(exc).__name__}: {exc}); the file is not usable as a "
                       "formation-lab log") from None


def contiguous(seen) -> int:
    """The last step k such that the states of steps 0..k are all there (-1 if not even 0)."""
    k = -1
    for present in seen:
        if not present:
            break
        k += 1
    return k


def truncate(traj, steps: int):
    """The trajectory cut to its first ``steps`` steps (states 0..steps)."""
    return traj.truncated(steps)


def warnings(rec: Recovery, partial: dict | None) -> list[str]:
    """What to tell the user about a log that is not whole (nothing for one that is)."""
    out = []
    if partial is not None:
        out.append(f"{rec.path}: partial log: {partial['steps']} of {partial['of']} steps; "
                   "what follows covers those only")
    if not rec.complete:
        out.append(f"{rec.path}: {rec.describe()}")
    return out


def fields(rec: Recovery, partial: dict | None) -> dict[str, Any]:
    """The keys a summary's ``log`` gets: ``partial`` ({"steps": K, "of": M}, or None when
    every step is there), ``complete`` and, for a log that is not, ``recovery``."""
    out: dict[str, Any] = {"partial": partial, "complete": rec.complete}
    if not rec.complete:
        out["recovery"] = rec.as_dict()
    return out


def recover_command(log: str | Path, out: str | Path, *, overwrite: bool = False,
                    as_json: bool = False) -> str:
    """``formation recover``: rewrite a log whole; returns what to print. LogError."""
    rec = scan(log)
    stats = rewrite(rec, out, overwrite=overwrite)
    steps = sorted(state_steps(rec))
    stats["source"] = rec.as_dict()
    stats["states"] = len(steps)
    if as_json:
        return json.dumps(stats)
    return (f"recover: {log}: {rec.describe()}\n"
            f"recover: wrote {stats['messages']} messages in {stats['chunks']} chunks "
            f"({len(steps)} world states) to {out}, complete and indexed")
