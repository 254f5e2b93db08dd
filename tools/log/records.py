"""One record of a log, read by mcap's own stream reader and record types, never past the
record's end; a chunk's records, by mcap's own ``breakup_chunk`` (decompression, CRC).

What is added to the library, and why: mcap's records read each length field as it comes
(``stream.read(n)``), so a damaged length would have Python allocate what it says (an
exabyte) or return short data that goes on parsing. Here the reader reads from ``Span``, the
bytes of one record, framed first (``head``: opcode and length, checked against the file), and
a field that runs past the record's end is ``Corrupt`` at once. A chunk is decompressed only
once its sizes agree (what it declares, at most MAX_CHUNK, and what its zstd or lz4 frame
says it holds: the library would otherwise size its buffer from the frame, or not at all for
lz4), and only with a compression MCAP has (the library takes any other as uncompressed).
mcap's Attachment reader skips the attachment's CRC; ``attachment_crc`` reads it.
"""

from __future__ import annotations

import struct
import zlib
from typing import BinaryIO

from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Attachment, Chunk, McapRecord
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

from agent.errors import FormationError

try:
    from zstandard import ZstdError
except ImportError:  # mcap then reads no zstd chunk at all (UnsupportedCompressionError)
    ZstdError = RuntimeError

MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK = 1 << 30  # [bytes] a chunk claiming more uncompressed data than this is corrupt
HEAD = struct.Struct("<BQ")  # every record's framing: opcode, then the length of its content
KNOWN = frozenset(int(op) for op in Opcode)
COMPRESSIONS = ("", "zstd", "lz4")
# The opcode and its name as the MCAP spec writes it (MESSAGE_INDEX -> MessageIndex).
NAMES = {int(op): "".join(w.capitalize() for w in op.name.split("_")) for op in Opcode}


class LogError(FormationError, ValueError):
    """A file that is not a readable log (not MCAP, not there), a log that holds nothing
    usable, or a rewrite that cannot be done; str() is one line. tools.log.reader.LogError is
    this class."""


class Corrupt(Exception):
    """A record that does not read; str() says why."""


def plural(count: int, what: str) -> str:
    return f"{count} {what}{'' if count == 1 else 's'}"


def op_name(op: int) -> str:
    return NAMES.get(op, f"opcode 0x{op:02x}")


class Span:
    """The bytes [start, end) of a file as mcap's reader reads them: a read of more than is
    left is Corrupt before anything is read or allocated."""

    def __init__(self, f: BinaryIO, start: int, end: int) -> None:
        self.f, self.pos, self.end = f, start, end
        f.seek(start)

    def read(self, n: int) -> bytes:
        if n > self.end - self.pos:
            raise Corrupt(f"a field of {n} bytes where {self.end - self.pos} are left")
        data = self.f.read(n)
        self.pos += len(data)
        if len(data) != n:
            raise Corrupt("the file is shorter than when it was measured")
        return data


def head(f: BinaryIO, at: int, size: int) -> tuple[int, int] | None:
    """(opcode, content length) of the record at ``at`` of a file of ``size`` bytes; None
    when fewer than the 9 bytes of the framing are left."""
    if size - at < HEAD.size:
        return None
    f.seek(at)
    return HEAD.unpack(f.read(HEAD.size))


def read_record(f: BinaryIO, at: int, length: int) -> McapRecord:
    """The record at ``at`` whose content is ``length`` bytes (its framing read by ``head``),
    parsed by mcap's StreamReader (a chunk is not broken up: ``chunk_records``); Corrupt if
    its fields do not fit in it or do not parse. Only for opcodes in KNOWN (the reader skips
    any other and would go on to the next record)."""
    span = Span(f, at, at + HEAD.size + length)
    try:
        return next(StreamReader(span, skip_magic=True, emit_chunks=True,
                                 record_size_limit=None).records)
    except (McapError, struct.error, ValueError) as exc:  # UnicodeDecodeError is a ValueError
        raise Corrupt(f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__) \
            from None


def chunk_span(chunk: Chunk) -> int:
    """How many bytes of its record's content a chunk's fields take."""
    return 8 + 8 + 8 + 4 + 4 + len(chunk.compression.encode()) + 8 + len(chunk.data)


def chunk_records(chunk: Chunk) -> list[McapRecord]:
    """The Schema, Channel and Message records of a chunk (mcap's breakup_chunk, its CRC
    checked) once its sizes agree; Corrupt if anything does not hold."""
    _check_sizes(chunk)
    try:
        return breakup_chunk(chunk, validate_crc=True)
    except CRCValidationError:
        raise Corrupt("CRC mismatch") from None
    except (McapError, struct.error, ValueError, RuntimeError, ZstdError) as exc:  # lz4: Runtime
        raise Corrupt(f"{chunk.compression or 'its records'}: {exc}") from None


def _check_sizes(chunk: Chunk) -> None:
    size, comp = chunk.uncompressed_size, chunk.compression
    if size > MAX_CHUNK:
        raise Corrupt(f"it claims {size} bytes uncompressed")
    if comp not in COMPRESSIONS:
        raise Corrupt(f"unknown compression {comp[:20]!r}")
    try:
        if comp == "zstd":
            import zstandard

            held = zstandard.frame_content_size(chunk.data)  # -1: the frame does not say
        elif comp == "lz4":
            import lz4.frame

            held = lz4.frame.get_frame_info(chunk.data)["content_size"] or -1
            if held < 0:
                raise Corrupt("an lz4 frame that does not say its size")
        else:
            held = len(chunk.data)
    except (ImportError, RuntimeError, ZstdError) as exc:  # lz4's errors are RuntimeErrors
        raise Corrupt(f"{comp}: {exc}") from None
    if held >= 0 and held != size:
        raise Corrupt(f"it decompresses to {held} bytes, not the {size} it declares")


def attachment_fields(a: Attachment) -> int:
    """How many bytes of its record's content an attachment's fields take, its CRC included."""
    return 8 + 8 + 4 + len(a.name.encode()) + 4 + len(a.media_type.encode()) + 8 + len(a.data) + 4


def attachment_crc(f: BinaryIO, at: int, a: Attachment) -> tuple[int, int]:
    """(the CRC written at the end of the attachment record at ``at``, read as ``a``; the CRC
    of its fields): mcap's Attachment reader skips it. A written CRC of 0 means none."""
    fields = attachment_fields(a) - 4
    f.seek(at + HEAD.size)
    body = f.read(fields + 4)
    return struct.unpack_from("<I", body, fields)[0], zlib.crc32(body[:fields])
