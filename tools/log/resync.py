"""Where to read on after a damaged record: the one part of reading a log that no MCAP library
does, since a reader that meets a record whose framing is broken (an opcode MCAP does not
have, a length past the end of the file) has no next record to go to.

``resync`` looks forward for the next record that can be trusted: a chunk or an attachment
whose framing is consistent and whose CRC holds (checked by mcap's own reader,
tools/log/records.py), or the DataEnd record. A candidate is first sifted on the few bytes of
its header (a CRC that is there, a compression MCAP has, lengths that add up), so that the
scan of a damaged file stays linear; only those that pass are read whole.
"""

from __future__ import annotations

import struct
from typing import BinaryIO

from mcap.opcode import Opcode
from mcap.records import Attachment, Chunk

from tools.log.records import (
    COMPRESSIONS,
    HEAD,
    Corrupt,
    attachment_crc,
    attachment_fields,
    chunk_records,
    read_record,
)

WINDOW = 1 << 20  # [bytes] read at a time while looking
DATA_END_HEAD = HEAD.pack(Opcode.DATA_END, 4)
# A chunk's fields before its compression's name: start and end times, uncompressed size,
# CRC, the name's length.
_CHUNK_FIELDS = struct.Struct("<QQQII")
_CHUNK_MIN = _CHUNK_FIELDS.size + 8  # and the length of its data
_ATTACHMENT_MIN = 8 + 8 + 4 + 4 + 8 + 4  # times, two empty strings, no data, its CRC


def resync(f: BinaryIO, size: int, start: int) -> int | None:
    """The offset of the next chunk or attachment whose framing is consistent and whose CRC
    holds, or of the DataEnd record, from ``start`` on (None if there is none)."""
    pos = start
    while pos < size:
        f.seek(pos)
        buf = f.read(WINDOW + 64)
        jd = buf.find(DATA_END_HEAD, 0, WINDOW + len(DATA_END_HEAD) - 1)
        if jd >= WINDOW:
            jd = -1
        candidates = sorted(_positions(buf, bytes([Opcode.CHUNK]), WINDOW)
                            + _positions(buf, bytes([Opcode.ATTACHMENT]), WINDOW))
        for j in candidates:
            if 0 <= jd < j:
                break
            if (_sound_chunk_at(f, size, pos + j) if buf[j] == Opcode.CHUNK
                    else _sound_attachment_at(f, size, pos + j)):
                return pos + j
        if jd >= 0:
            return pos + jd
        pos += WINDOW
    return None


def _positions(buf: bytes, byte: bytes, end: int) -> list[int]:
    out, i = [], buf.find(byte, 0, end)
    while i >= 0:
        out.append(i)
        i = buf.find(byte, i + 1, end)
    return out


def _sound_chunk_at(f: BinaryIO, size: int, at: int) -> bool:
    f.seek(at)
    head = f.read(HEAD.size + _CHUNK_MIN + 8)
    if len(head) < HEAD.size + _CHUNK_MIN:
        return False
    _, length = HEAD.unpack_from(head, 0)
    if length < _CHUNK_MIN or length > size - at - HEAD.size:
        return False
    *_, crc, clen = _CHUNK_FIELDS.unpack_from(head, HEAD.size)
    name_at = HEAD.size + _CHUNK_FIELDS.size
    if crc == 0 or clen > 8 or name_at + clen + 8 > len(head):
        return False
    if head[name_at:name_at + clen].decode("latin-1") not in COMPRESSIONS:
        return False
    (n,) = struct.unpack_from("<Q", head, name_at + clen)
    if n != length - _CHUNK_MIN - clen:
        return False
    try:
        chunk = read_record(f, at, length)
        if not isinstance(chunk, Chunk):
            return False
        chunk_records(chunk)
    except Corrupt:
        return False
    return True


def _sound_attachment_at(f: BinaryIO, size: int, at: int) -> bool:
    f.seek(at)
    head = f.read(HEAD.size)
    if len(head) < HEAD.size:
        return False
    _, length = HEAD.unpack(head)
    if length < _ATTACHMENT_MIN or length > size - at - HEAD.size:
        return False
    try:
        a = read_record(f, at, length)
    except Corrupt:
        return False
    if not isinstance(a, Attachment) or attachment_fields(a) != length:
        return False  # its fields must fill the record exactly
    written, computed = attachment_crc(f, at, a)
    return written != 0 and written == computed
