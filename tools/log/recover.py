"""Reading any formation-lab MCAP log, complete or not, and rewriting it as a complete one.

A log is an MCAP file (https://mcap.dev/spec): the magic, a Header record, then records each
framed as ``opcode (1 byte) | length (u64) | content``. tools/log/recorder.py writes the run's
Metadata and the scenario Attachment first, then one ZSTD Chunk per second of sim time (the
Schema, Channel and Message records inside it, with a CRC of the uncompressed bytes), each
followed by its MessageIndex records; ``close`` adds DataEnd, the summary section (schemas
and channels again, Statistics, ChunkIndex, AttachmentIndex, MetadataIndex, SummaryOffset),
the Footer and the closing magic. A recorder killed outright leaves the file as it was at its
last flush: every chunk before it whole, no summary and no footer.

``scan(path)`` (tools/log/scan.py) reads what is there. Every record is read by mcap's own
stream reader and record types, and every chunk broken up by mcap's ``breakup_chunk`` with its
CRC checked; what formation-lab adds (tools/log/records.py) keeps any length field, however
absurd, from allocating more than the record it is in, and checks what the library leaves out
(the sizes a chunk declares against its frame, the CRCs of attachments and of the summary):

- *indexed*, when the footer, the summary (its CRC) and the statistics agree: the chunks,
  metadata and attachments are read where their indexes say. When every one of them holds,
  the log is whole and its messages are read by mcap's indexed reader itself;
- otherwise a *forward stream* read of the records from the start, which stops cleanly at the
  first record the file ends inside (the tail of a killed recorder). A chunk whose framing is
  consistent but whose content does not decompress or fails its CRC is skipped and reading
  goes on at the next record; a record whose framing is broken (an opcode that does not exist,
  a length beyond the file, fields that do not add up) makes the reader look forward for the
  next chunk or attachment whose framing is consistent and whose CRC holds, or for the
  DataEnd record (tools/log/resync.py: what no library does), and stop if there is none.
  After DataEnd it reads on through the summary (its schemas, channels and statistics) as far
  as the file goes.

A chunk counts once it decompressed (at most MAX_CHUNK bytes, as many as it declares) and its
CRC held; a chunk cut by the end of the file is not used (its CRC cannot be checked). A
chunk's time range is taken from its messages, not from its header (which no CRC covers).
Metadata records have no CRC in MCAP: they are only checked to parse. What was recovered,
and what was not and why, is in the ``Recovery`` it returns (tools/log/recovery.py), which
also gives the header, metadata, schemas, channels, attachments and messages
(``iter_messages``: in file order, or in log-time order with ties in file order, as mcap's
indexed reader orders them). A file that is not MCAP at all raises ``LogError`` (one line).

``rewrite(recovery, out)`` writes every recovered record as a complete, indexed MCAP (summary,
chunk and message indexes, statistics; one chunk per original chunk), behind ``formation
recover LOG --out FIXED.mcap``.

The rest of this module is particular to formation-lab: the run's contiguous steps, a
trajectory cut to them, and the lines that say what a partial log holds.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

from tools.log.records import LogError
from tools.log.recovery import Recovery
from tools.log.scan import scan

RECOVERY_META = "formation-lab-recovery"  # metadata record added by rewrite()

__all__ = ["LogError", "RECOVERY_META", "Recovery", "contiguous", "fields", "held_note",
           "misfits", "recover_command", "rewrite", "rows", "scan", "state_steps", "truncate",
           "warnings"]


# --- rewriting ------------------------------------------------------------------------------


def rewrite(rec: Recovery, out: str | Path, *, overwrite: bool = False,
            note: tuple[int, str] | None = None) -> dict[str, Any]:
    """Write what ``rec`` recovered to ``out`` as a complete, indexed MCAP (ZSTD chunks, one per
    recovered chunk; summary, indexes, statistics), with a '{RECOVERY_META}' metadata record
    saying where it came from. ``note``: (log time [ns], text) of a warning on ``/events``
    (foxglove.Log), written at that time and again at the log's last, that a user reads in the
    layout's events panel (a partial log says so there, at its start and at its end). The file
    appears whole or not at all (written next to ``out``, then renamed). LogError if ``out``
    exists (unless ``overwrite``) or cannot be written."""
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
            counts = _write_recovered(rec, stream, note)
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


def _write_recovered(rec: Recovery, stream: BinaryIO,
                     note: tuple[int, str] | None = None) -> dict[str, int]:
    """Every recovered record into ``stream`` as a new MCAP (and ``note``: see rewrite); the
    counts written."""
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
    written = chunks = last = 0
    if note is not None:
        written, chunks = _write_note(w, rec, channel_ids, schema_ids, note), 1
    for msgs in rec.iter_chunks():
        for m in msgs:
            w.add_message(channel_id=channel_ids[m.channel_id], log_time=m.log_time,
                          data=m.data, publish_time=m.publish_time, sequence=m.sequence)
            last = max(last, m.log_time)
        written += len(msgs)
        if msgs:
            chunks += 1
            w.flush()  # keep the original chunk boundaries (a second of sim time)
    if note is not None and last > note[0]:  # and at its end: the last line a Log panel shows
        written += _write_note(w, rec, channel_ids, schema_ids, (last, note[1]))
        chunks += 1
    w.finish()
    stream.flush()
    os.fsync(stream.fileno())
    return {"messages": written, "chunks": chunks, "channels": len(channel_ids),
            "schemas": len(schema_ids)}


def _write_note(w, rec: Recovery, channel_ids: dict[int, int], schema_ids: dict[int, int],
                note: tuple[int, str]) -> int:
    """The note as a foxglove.Log warning on /events (registered if the log had none), in a
    chunk of its own; the messages written (1). ``channel_ids`` maps the log's channel ids (and
    /events, once registered here) to the new file's."""
    from foxglove.messages import Log, LogLevel, Timestamp

    from tools.log.breaches import EVENT_SOURCE
    from tools.log.recorder import EVENTS_TOPIC
    from tools.log.scene import protobuf_schema

    t, text = note
    topic = {c.topic: cid for cid, c in rec.channels.items()}
    if EVENTS_TOPIC in topic:
        channel = channel_ids[topic[EVENTS_TOPIC]]
    elif EVENTS_TOPIC in channel_ids:  # registered by the first note
        channel = channel_ids[EVENTS_TOPIC]
    else:
        s = protobuf_schema("foxglove.Log")
        sid = next((schema_ids[i] for i, x in rec.schemas.items() if x.name == s.name), None)
        if sid is None:
            sid = w.register_schema(name=s.name, encoding=s.encoding, data=s.data)
        channel = channel_ids[EVENTS_TOPIC] = w.register_channel(
            topic=EVENTS_TOPIC, message_encoding="protobuf", schema_id=sid)
    msg = Log(timestamp=Timestamp(sec=t // 10**9, nsec=t % 10**9), level=LogLevel.Warning,
              message=text, name=EVENT_SOURCE, file="", line=0)
    w.add_message(channel_id=channel, log_time=t, data=msg.encode(), publish_time=t)
    w.flush()
    return 1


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


def state_steps(rec: Recovery, window=None) -> set[int]:
    """The steps whose world state the log holds: with the run's ``window``
    (agent/protocol/window.py), of the states that are messages of the run; without one (a
    log whose scenario cannot be read), of those whose step can be read."""
    steps = set()
    for _, ch, m in rec.iter_messages(False, only=rec.channel_ids(STATE_SCHEMA)):
        try:
            if window is not None:
                steps.add(window.logged(ch.topic, STATE_SCHEMA, m.data).step)
            else:
                step = json.loads(m.data)["step"]
                if isinstance(step, int):
                    steps.add(step)
        except (ValueError, KeyError, TypeError, RecursionError):  # ProtocolError is one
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


def held_note(steps: list[int], run: tuple[int, float, int]) -> tuple[float, str] | None:
    """How much of its run a log holds, and the line that says so, for a partial one (None when
    every step is there). ``steps``: its world states' steps; ``run``: the scenario's steps, dt
    and the log's time origin [ns]."""
    total, dt, _origin = run
    present = set(steps)
    last = -1
    while last + 1 in present:
        last += 1
    if last >= total:
        return None
    held = max(last, 0) * dt
    return held, (f"PARTIAL LOG: it holds {held:.1f} of the run's {total * dt:g} s without a "
                  f"gap (steps 0-{max(last, 0)} of {total}; {len(present)} of {total + 1} "
                  "world states)")


def recover_command(log: str | Path, out: str | Path, *, overwrite: bool = False,
                    as_json: bool = False, window=None, rec: Recovery | None = None,
                    run: tuple[int, float, int] | None = None) -> str:
    """``formation recover``: rewrite a log whole; returns what to print. LogError.
    ``window``: the run's, to count only the world states that are messages of the run;
    ``rec``: the log, scanned already; ``run`` (the scenario's steps, dt and the log's time
    origin [ns]): a partial log then says how much of the run it holds, in the lines printed
    and as a warning at its start on /events."""
    rec = scan(log) if rec is None else rec
    steps = sorted(state_steps(rec, window))  # before: ``out`` may be the log itself
    partial = held_note(steps, run) if run is not None else None
    note = (run[2], partial[1]) if partial is not None and run is not None else None
    stats = rewrite(rec, out, overwrite=overwrite, note=note)
    stats["source"] = rec.as_dict()
    stats["states"] = len(steps)
    if run is not None:
        stats["held_s"] = partial[0] if partial else run[0] * run[1]
        stats["duration_s"] = run[0] * run[1]
    if as_json:
        return json.dumps(stats)
    return (f"recover: {log}: {rec.describe()}\n"
            f"recover: wrote {stats['messages']} messages in {stats['chunks']} chunks "
            f"({len(steps)} world states) to {out}, complete and indexed"
            + (f"\nrecover: {partial[1]}" if partial else ""))
