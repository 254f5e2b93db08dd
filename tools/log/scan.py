"""Scanning a log: by its index when its footer, summary and statistics are intact, else front
to back, resynchronising after a damaged record (tools/log/recover.py describes both)."""

from __future__ import annotations

import os
import zlib
from pathlib import Path

from mcap.records import Channel, Schema

from tools.log.records import (
    DATA_END_HEAD,
    FOOTER_LEN,
    HEAD,
    MAGIC,
    OP_ATTACHMENT,
    OP_ATTACHMENT_INDEX,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_METADATA,
    OP_METADATA_INDEX,
    OP_SCHEMA,
    OP_STATISTICS,
    U32,
    U64,
    ChunkRef,
    Corrupt,
    Fields,
    LogError,
    chunk_records,
    op_name,
    parse,
)
from tools.log.recovery import Recovery


class Scanner:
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
        """Check a chunk (decompress, CRC, records); Corrupt if it does not hold."""
        schemas, channels, counts, times = [], [], {}, []
        for op, r in chunk_records(body, ids=True):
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
            r = parse(op, body)
        except Corrupt as exc:
            if op == OP_CHUNK:
                rec.skipped_chunks += 1
            rec.note(offset, f"corrupt {op_name(op)} record ({exc}); skipped")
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
        op, length = HEAD.unpack_from(foot, 0)
        if op != OP_FOOTER or length != 20:
            return None
        start, offsets_start, crc = parse(OP_FOOTER, foot[9:])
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
                op, length = HEAD.unpack_from(data, p)
                if length > len(data) - p - 9:
                    return None
                out.setdefault(op, []).append(parse(op, data[p + 9:p + 9 + length]))
                p += 9 + length
        except Corrupt:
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
        op, n = HEAD.unpack_from(head, 0) if len(head) == 9 else (0, 0)
        if op != want or (length is not None and n + 9 != length) \
                or n > self.size - offset - 9:
            self.rec.skipped_chunks += want == OP_CHUNK
            self.rec.note(offset, f"the {op_name(want)} record an index points at is not there "
                          f"whole (a record ({op_name(op)}) of {n} bytes"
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
            op, length = HEAD.unpack_from(self.read_at(p, 9), 0)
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
                rec.note(p, f"the file ends inside a {op_name(op)} record "
                         f"({size - p - 9} of its {length} bytes)")
                break
            if op == OP_FOOTER:
                why = "a Footer record that does not end the file with the closing magic"
            elif valid:
                why = (f"a record ({op_name(op)}) whose length {length} runs past the end of "
                       "the file")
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
        _, length = HEAD.unpack_from(head, 0)
        if length < 32 or length > self.size - at - 9:
            return False
        body = self.read_at(at + 9, length)
        try:
            f = Fields(body)
            f.take(16)
            f.take(f.u32())
            f.take(f.u32())
            f.take(f.u64())
            (crc,) = U32.unpack_from(f.take(4))
        except Corrupt:
            return False
        return f.p == length and crc != 0 and zlib.crc32(body[:-4]) == crc

    def _sound_chunk_at(self, at: int) -> bool:
        head = self.read_at(at, 9 + 40 + 8)
        if len(head) < 9 + 40:
            return False
        _, length = HEAD.unpack_from(head, 0)
        if length < 40 or length > self.size - at - 9:
            return False
        (crc,) = U32.unpack_from(head, 9 + 24)
        (clen,) = U32.unpack_from(head, 9 + 28)
        if crc == 0 or clen > 8 or 9 + 40 + clen > len(head):
            return False
        comp = head[9 + 32:9 + 32 + clen]
        if comp not in (b"", b"zstd", b"lz4"):
            return False
        (n,) = U64.unpack_from(head, 9 + 32 + clen)
        if n != length - 40 - clen:
            return False
        body = self.read_at(at + 9, length)
        try:
            for _ in chunk_records(body):
                pass
        except Corrupt:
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
        f = Fields(body)
        f.take(28)
        f.take(f.u32())
        f.take(f.u64())
    except Corrupt:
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
            s = Scanner(path, f, size)
            if not s.indexed():
                s.rec = Recovery(path=path, size=size)
                s.stream()
        except OSError as exc:
            raise LogError(f"{path}: cannot read: {exc.strerror or exc}") from None
    rec = s.rec
    if rec.orphans:
        rec.problems.append(f"{rec.orphans} messages on channels whose definition was lost")
    return rec
