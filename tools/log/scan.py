"""Scanning a log for what it holds: by its index when its footer, summary and statistics are
intact, else front to back, going on after a damaged record (tools/log/recover.py describes
both). Every record is read by mcap's reader (tools/log/records.py); what the scan adds is
the order of the reads, the checks MCAP's index implies and the library does not make (the
summary's CRC, the counts of the statistics against the indexes, a Footer only at the end),
and where to go on after damage (tools/log/resync.py).
"""

from __future__ import annotations

import os
import stat
import zlib
from pathlib import Path
from typing import BinaryIO

from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    Footer,
    Header,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
)

from tools.log.records import (
    HEAD,
    KNOWN,
    MAGIC,
    Corrupt,
    LogError,
    attachment_crc,
    chunk_records,
    chunk_span,
    head,
    op_name,
    read_record,
)
from tools.log.recovery import ChunkRef, Recovery
from tools.log.resync import resync

FOOTER_LEN = HEAD.size + 20  # a Footer record: summary start, summary offset start, CRC


class Scanner:
    def __init__(self, path: Path, f: BinaryIO, size: int) -> None:
        self.f, self.size = f, size
        self.rec = Recovery(path=path, size=size)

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

    def chunk(self, offset: int, length: int, chunk: Chunk) -> ChunkRef:
        """Check a chunk (sizes, decompression, CRC, records); Corrupt if it does not hold."""
        schemas, channels, counts, times = [], [], {}, []
        for r in chunk_records(chunk):
            if isinstance(r, Message):
                counts[r.channel_id] = counts.get(r.channel_id, 0) + 1
                times.append(r.log_time)
            elif isinstance(r, Schema):
                schemas.append(r)
            elif isinstance(r, Channel):
                channels.append(r)
        for s in schemas:
            self.add_schema(s)
        for c in channels:
            self.add_channel(c)
        return ChunkRef(offset=offset, length=HEAD.size + length,
                        start_time=min(times, default=0), end_time=max(times, default=0),
                        counts=counts)

    def record(self, offset: int, op: int, length: int) -> tuple[bool, int | None]:
        """Take the record at ``offset`` (framed as ``op``, ``length``): whether it is sound,
        and how far its fields reach (a chunk's may end before its length field says, which
        the stream read then trusts; None when they do not fit in it)."""
        rec = self.rec
        if op not in KNOWN:  # a record of a kind MCAP leaves to others (opcode >= 0x80)
            return True, length
        span = None
        try:
            r = read_record(self.f, offset, length)
            span = chunk_span(r) if isinstance(r, Chunk) else length
            if isinstance(r, Chunk):
                rec.chunks.append(self.chunk(offset, length, r))
            elif isinstance(r, Attachment):
                written, computed = attachment_crc(self.f, offset, r)
                if written and written != computed:
                    raise Corrupt("CRC mismatch")
        except Corrupt as exc:
            rec.skipped_chunks += op == Opcode.CHUNK
            rec.note(offset, f"corrupt {op_name(op)} record ({exc}); skipped")
            return False, span
        if isinstance(r, Header):
            rec.header = rec.header or r
        elif isinstance(r, Schema):
            self.add_schema(r)
        elif isinstance(r, Channel):
            self.add_channel(r)
        elif isinstance(r, Message):
            rec.loose.append((offset, r))
        elif isinstance(r, Metadata):
            rec.metadata.append(r)
        elif isinstance(r, Attachment):
            rec.attachments.append(r)
        elif isinstance(r, Statistics):
            rec.statistics = r
        return True, span

    # --- indexed reading -------------------------------------------------------------------

    def summary(self) -> list | None:
        """The summary section's records, if the footer and the summary are intact (else
        None, with nothing noted: the stream read says what is wrong)."""
        size, footer_at = self.size, self.size - len(MAGIC) - FOOTER_LEN
        if footer_at < len(MAGIC):
            return None
        self.f.seek(size - len(MAGIC))
        if self.f.read(len(MAGIC)) != MAGIC or head(self.f, footer_at, size) != (
                Opcode.FOOTER, FOOTER_LEN - HEAD.size):
            return None
        try:
            footer = read_record(self.f, footer_at, FOOTER_LEN - HEAD.size)
        except Corrupt:
            return None
        start = footer.summary_start if isinstance(footer, Footer) else 0
        if start == 0 or not 8 <= start <= footer_at:
            return None
        # The summary's CRC runs from its start through the footer's fields before the CRC
        self.f.seek(start)
        crc = zlib.crc32(self.f.read(footer_at + HEAD.size + 16 - start))
        if footer.summary_crc and crc != footer.summary_crc:
            return None
        out, p = [], start
        try:
            while p < footer_at:
                framing = head(self.f, p, footer_at)
                if framing is None or framing[1] > footer_at - p - HEAD.size:
                    return None
                if framing[0] in KNOWN:
                    out.append(read_record(self.f, p, framing[1]))
                p += HEAD.size + framing[1]
        except Corrupt:
            return None
        return out

    def indexed(self) -> bool:
        s = self.summary()
        stats = [r for r in s or () if isinstance(r, Statistics)]
        if len(stats) != 1:
            return False
        st = stats[0]
        chunks = [(r.chunk_start_offset, r.chunk_length) for r in s if isinstance(r, ChunkIndex)]
        metas = [(r.offset, r.length) for r in s if isinstance(r, MetadataIndex)]
        atts = [(r.offset, r.length) for r in s if isinstance(r, AttachmentIndex)]
        if (st.chunk_count != len(chunks) or st.metadata_count != len(metas)
                or st.attachment_count != len(atts)
                or (st.chunk_count == 0 and st.message_count > 0)):
            return False  # indexes missing: only the stream read sees everything
        rec = self.rec
        rec.method, rec.footer, rec.statistics = "indexed", True, st
        for r in s:
            if isinstance(r, Schema):
                self.add_schema(r)
            elif isinstance(r, Channel):
                self.add_channel(r)
        self.framed(8, Opcode.HEADER)
        for offset, length, op in sorted({(o, n, Opcode.METADATA) for o, n in metas}
                                         | {(o, n, Opcode.ATTACHMENT) for o, n in atts}
                                         | {(o, n, Opcode.CHUNK) for o, n in chunks}):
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
        op, n = head(self.f, offset, self.size) or (0, 0)
        if op != want or (length is not None and n + HEAD.size != length) \
                or n > self.size - offset - HEAD.size:
            self.rec.skipped_chunks += want == Opcode.CHUNK
            self.rec.note(offset, f"the {op_name(want)} record an index points at is not there "
                          f"whole (a record ({op_name(op)}) of {n} bytes"
                          + ("" if length is None else f" where the index says {length - 9}")
                          + "); skipped")
            return False
        return self.record(offset, op, n)[0]

    # --- stream reading --------------------------------------------------------------------

    def stream(self) -> None:
        rec, size, p = self.rec, self.size, 8
        suspect = None  # where a record that did not parse began: resync from just after it
        while True:
            if p == size:
                rec.note(p, "the file ends here, with no footer")
                break
            framing = head(self.f, p, size)
            if framing is None:
                rec.note(p, f"the file ends inside a record header ({size - p} of 9 bytes)")
                break
            op, length = framing
            valid = op in KNOWN or op >= 0x80
            fits = length <= size - p - HEAD.size
            if op == Opcode.FOOTER and fits:
                if p + FOOTER_LEN + len(MAGIC) == size and length == FOOTER_LEN - HEAD.size \
                        and self._ends_with_magic():
                    rec.footer = True
                    p = size
                    break
                valid = False  # a footer anywhere else is not one
            if valid and fits:
                ok, span = self.record(p, op, length)
                if ok:
                    suspect = None
                    if span is not None and span < length:
                        # a sound chunk in a record longer than its fields: trust the fields
                        rec.note(p, f"a Chunk record of {length} bytes whose fields end at "
                                 f"{span}; read on from there")
                        length = span
                elif not (op == Opcode.CHUNK and span == length):
                    suspect = p if suspect is None else suspect
                # a sound record, or one whose framing may hold (a chunk whose fields add up
                # to its length): go on after it; if what follows is not a record, the next
                # turn looks for one from just after ``suspect``
                p += HEAD.size + length
                continue
            nxt = self._after_damage(p, op, length, valid, suspect)
            if nxt is None:
                break
            p, suspect = nxt, None
        rec.read_to = p
        self.tally()

    def _after_damage(self, p: int, op: int, length: int, valid: bool, suspect: int | None
                      ) -> int | None:
        """Where to read on after the record at ``p`` did not frame (None: nowhere), noted."""
        rec, size = self.rec, self.size
        nxt = resync(self.f, size, (p if suspect is None else suspect) + 1)
        if valid and nxt is None:
            # the file ends inside this record: the tail of a writer that was killed (or a
            # corrupt length; only a later sound chunk could tell, and there is none)
            rec.cut_chunk = op == Opcode.CHUNK
            rec.note(p, f"the file ends inside a {op_name(op)} record "
                     f"({size - p - 9} of its {length} bytes)")
            return None
        if op == Opcode.FOOTER:
            why = "a Footer record that does not end the file with the closing magic"
        elif valid:
            why = f"a record ({op_name(op)}) whose length {length} runs past the end of the file"
        else:
            why = f"not a record (opcode 0x{op:02x})"
        rec.skipped_chunks += op == Opcode.CHUNK
        if nxt is None:
            rec.note(p, f"corrupt: {why}; nothing readable after it")
            return None
        rec.note(p, f"corrupt: {why}; resumed at byte {nxt}")
        return nxt

    def _ends_with_magic(self) -> bool:
        self.f.seek(self.size - len(MAGIC))
        return self.f.read(len(MAGIC)) == MAGIC


def scan(path: str | Path) -> Recovery:
    """Read what a log holds (see tools/log/recover.py). LogError if the file cannot be
    opened or is not MCAP."""
    path = Path(path)
    try:  # without blocking: a FIFO must not hang the open (then it is refused below)
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except OSError as exc:
        raise LogError(f"{path}: cannot open: {exc.strerror}") from None
    kind = os.fstat(fd).st_mode
    if not stat.S_ISREG(kind):
        os.close(fd)
        what = "a directory" if stat.S_ISDIR(kind) else "a device, a FIFO or a socket"
        raise LogError(f"{path}: not a regular file ({what}); a log is an MCAP file")
    f = os.fdopen(fd, "rb")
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
