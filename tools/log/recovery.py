"""What a log holds that could be read (``Recovery``), and its messages read back from the
file: in file order, or in log-time order with ties in file order.

Each chunk found sound is read again by mcap's reader when its turn comes (records.py). The
merge of the chunks in log-time order is the one mcap's indexed reader makes (a heap of the
chunks keyed by their first log time, each opened when it comes up, ties in file order), but
written here: that reader needs a whole index, which a cut log does not have, and one merge
for every log is also the cheaper one (mcap's queue compares its items in Python: a pass over
the 193,204 messages of a 34 MB log took 3.3 s of CPU through it, 1.8 s here).
tests/test_logrecover.py checks that a whole log gives exactly the order of mcap's reader."""

from __future__ import annotations

import contextlib
import heapq
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    Header,
    Message,
    Metadata,
    Schema,
    Statistics,
)

from tools.log.records import HEAD, Corrupt, LogError, chunk_records, plural, read_record


@dataclass(frozen=True)
class ChunkRef:
    """A chunk that decompressed and passed its CRC."""

    offset: int  # of its record
    length: int  # of its record, framing included
    start_time: int  # the first and last log times of its messages (read from them: the
    end_time: int  # chunk's own header fields are not covered by its CRC)
    counts: dict[int, int] = field(default_factory=dict, compare=False)  # channel id -> n

    @property
    def messages(self) -> int:
        return sum(self.counts.values())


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
        chunks = plural(len(self.chunks), "complete chunk")
        what = (f"{plural(self.messages, 'message')} in {chunks}"
                + (f" ({plural(self.skipped_chunks, 'corrupt chunk')} skipped)"
                   if self.skipped_chunks else ""))
        if self.expected_messages is not None and self.expected_messages != self.messages:
            what += f", of {self.expected_messages} in its statistics"
        if self.complete:
            return f"complete ({what})"
        return (f"{'incomplete' if not self.footer else 'damaged'}, read "
                f"{'by its index' if self.method == 'indexed' else 'front to back'}: {what}"
                + (f"; {self.problems[0]}" if self.problems else "")
                + (f" (and {plural(len(self.problems) - 1, 'more problem')})"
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
        try:
            chunk = read_record(f, c.offset, c.length - HEAD.size)
            if not isinstance(chunk, Chunk):
                raise Corrupt("no chunk there")
            records = chunk_records(chunk)
        except Corrupt:
            return []  # the file changed since it was scanned
        return [r for r in records if isinstance(r, Message)
                and (only is None or r.channel_id in only)]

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
