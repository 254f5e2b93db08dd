"""Logs that survive crashes (issue 11, point 3): tools/log/recover.py on real files.

Every log here is a real one (``formation simulate --record`` or a real ``formation launch``),
then cut, or damaged byte by byte. What is recovered is judged against the whole log read by
mcap's own indexed reader (CRCs checked), and the rewritten logs are opened with it (and with
Foxglove's JS MCAP stack, /work/shared/checks/mcap-node, where it is installed).
"""

from __future__ import annotations

import io
import json
import os
import random
import shutil
import signal
import struct
import subprocess
from pathlib import Path

import pytest
from mcap.reader import make_reader

from agent.zenoh_bus import free_port, loopback
from tools.log import reader as logread
from tools.log import recover as logrecover

from . import procs
from .conftest import TWO, run_formation

NODE_CHECK = Path("/work/shared/checks/mcap-node/run.sh")
METRICS = ["steps", "min_distance", "min_distance_time", "min_distance_pair", "collisions",
           "converged", "convergence_time", "final_formation_error", "shape_error", "max_abs_u",
           "max_abs_u_xy", "max_norm_u", "max_speed", "rvf_switches", "rvf_jumps",
           "u_total_variation", "amax_active_time", "amax_active_agent_time"]


# --- helpers ---------------------------------------------------------------------------------


def whole(path):
    """(summary, [(topic, log_time, publish_time, sequence, data)] in file order, metadata,
    attachments) of a complete log, read by mcap's indexed reader with CRCs checked."""
    with open(path, "rb") as f:
        r = make_reader(f, validate_crcs=True)
        summary = r.get_summary()
        msgs = [(c.topic, m.log_time, m.publish_time, m.sequence, m.data)
                for _, c, m in r.iter_messages(log_time_order=False)]
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
        atts = [(a.name, a.media_type, a.data) for a in r.iter_attachments()]
    return summary, msgs, meta, atts


def chunks_of(path):
    """The chunk indexes of a complete log, in file order."""
    with open(path, "rb") as f:
        return sorted(make_reader(f).get_summary().chunk_indexes,
                      key=lambda c: c.chunk_start_offset)


def chunk_messages(path, ci):
    """The messages of one chunk of a complete log, read by mcap's own code (CRC checked)."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    with open(path, "rb") as f:
        channels = make_reader(f).get_summary().channels
        f.seek(ci.chunk_start_offset + 9)
        chunk = Chunk.read(ReadDataStream(f))
    return [(channels[m.channel_id].topic, m.log_time, m.publish_time, m.sequence, m.data)
            for m in breakup_chunk(chunk, validate_crc=True) if isinstance(m, Message)]


def data_end(path) -> int:
    """Where the DataEnd record of a complete log begins (where a killed recorder's file would
    end, give or take the last chunk)."""
    with open(path, "rb") as f:
        f.seek(-(8 + 29), io.SEEK_END)
        foot = f.read(29)
    (summary_start,) = struct.unpack_from("<Q", foot, 9)
    return summary_start - 13


def recovered(rec):
    return [(c.topic, m.log_time, m.publish_time, m.sequence, m.data)
            for _, c, m in rec.iter_messages(log_time_order=False)]


def steps_of(path) -> int:
    """How many steps `formation report` would cover (-1: it refuses the file)."""
    try:
        log = logread.open_log(path)
        part = logread.partial(log)
    except logread.LogError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc)
        return -1
    return log.scenario.steps if part is None else part["steps"]


def one_line_error(r: subprocess.CompletedProcess, *words: str) -> None:
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    for bad in ("Traceback", "MemoryError", "ZstdError"):
        assert bad not in r.stderr, r.stderr
    for w in words:
        assert w in r.stderr, (w, r.stderr)


def report(path, *args):
    r = run_formation("report", path, "--json", *args)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    return json.loads(r.stdout), r.stderr


def replay(path):
    """`formation replay` of the whole log, as fast as it goes, to nobody; (rc, stderr)."""
    r = run_formation("replay", path, "--speed", "1000", "--listen", loopback(free_port()),
                      timeout=120)
    for bad in ("Traceback", "MemoryError", "ZstdError"):
        assert bad not in r.stderr, r.stderr
    return r.returncode, r.stderr


def node_check(path) -> None:
    """Foxglove's own JS MCAP stack reads every message of the log (where it is installed)."""
    if not NODE_CHECK.exists() or shutil.which("node") is None:
        return
    r = subprocess.run([str(NODE_CHECK), str(path)], capture_output=True, text=True,
                       timeout=600)
    if "npm could not install" in r.stdout + r.stderr:
        return  # no registry here: the check itself cannot run
    assert r.returncode == 0 and "OK: all messages decoded" in r.stdout, r.stdout + r.stderr


@pytest.fixture(scope="module")
def sim1(tmp_path_factory):
    """A 1 s simulated two-agent run (100 steps, two chunks), for the truncation sweep."""
    path = tmp_path_factory.mktemp("sim1") / "sim1.mcap"
    r = run_formation("simulate", TWO, "--set", "scenario.duration=1", "--record", path)
    assert r.returncode == 0, r.stderr
    return path


# --- a whole log -----------------------------------------------------------------------------


def test_a_whole_log_is_read_by_its_index_exactly_as_mcap_reads_it(sim_log):
    rec = logrecover.scan(sim_log)
    summary, msgs, meta, atts = whole(sim_log)
    assert rec.complete and rec.method == "indexed" and not rec.problems
    assert rec.messages == summary.statistics.message_count == len(msgs)
    assert len(rec.chunks) == len(summary.chunk_indexes)
    assert recovered(rec) == msgs
    with open(sim_log, "rb") as f:  # log-time order: the same, ties included
        ordered = [(c.topic, m.log_time, m.sequence) for _, c, m in make_reader(f).iter_messages()]
    assert [(c.topic, m.log_time, m.sequence) for _, c, m in rec.iter_messages()] == ordered
    assert {m.name: dict(m.metadata) for m in rec.metadata} == meta
    assert [(a.name, a.media_type, a.data) for a in rec.attachments] == atts
    r = run_formation("report", sim_log)
    assert r.returncode == 0 and r.stderr == "" and "partial log" not in r.stdout


# --- truncation ------------------------------------------------------------------------------


@pytest.mark.slow  # real processes, or a cut at hundreds of offsets
def test_a_log_cut_anywhere_recovers_a_monotone_number_of_steps(sim1, tmp_path):
    """In the last 2 KB (the summary section), every offset around each record's framing and
    in the footer, and every 8th between (each of those cuts is the same forward read of the
    whole data section, and every offset took a minute of the suite); every 16th in the 2 KB
    before the data section ends, the bytes around every chunk boundary and a sample across
    the file: nothing raised but the one-line LogError, and never fewer steps from a longer
    prefix."""
    data = sim1.read_bytes()
    size, end = len(data), data_end(sim1)
    offsets = set(range(size - 2048, size, 8)) | {size - 2048} | set(range(size - 48, size))
    at = end  # the summary's records, from the DataEnd record on to the footer
    while at + 9 <= size - 8:
        if at >= size - 2048 - 9:
            offsets |= set(range(max(at - 9, size - 2048), at + 10))
        at += 9 + struct.unpack_from("<BQ", data, at)[1]
    assert at == size - 8  # the records were walked to the footer's end
    offsets |= set(range(end - 2048, end + 13, 16))
    for c in chunks_of(sim1):
        for edge in (c.chunk_start_offset, c.chunk_start_offset + c.chunk_length):
            offsets |= set(range(edge - 10, edge + 11))
    offsets |= set(random.Random(7).sample(range(size), 150)) | {0, 1, 7, 8, 9, 30, 40}
    cut = tmp_path / "cut.mcap"
    got = {}
    with open(cut, "wb") as f:  # one file, cut shorter and shorter
        f.write(data)
    for off in sorted(offsets, reverse=True):
        os.truncate(cut, off)
        got[off] = steps_of(cut)
    steps = [got[o] for o in sorted(got)]
    assert all(a <= b for a, b in zip(steps, steps[1:], strict=False)), "not monotone"
    assert got[size - 1] == got[size - 2048] == 100  # the summary and footer are not needed
    assert got[end] == 100  # the data section alone holds every step
    assert got[0] == got[40] == -1
    assert len(set(steps)) >= 3  # nothing, the first chunk, everything


def test_the_report_of_a_cut_log_covers_the_recovered_steps_only(sim_log, tmp_path):
    data = sim_log.read_bytes()
    c = chunks_of(sim_log)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:c[2].chunk_start_offset + 100])  # two whole chunks, then a cut
    rep, err = report(cut)
    k = rep["log"]["partial"]["steps"]
    assert rep["log"]["partial"] == {"steps": k, "of": 300} and 150 <= k < 300
    assert rep["steps"] == k and rep["duration"] == pytest.approx(k * 0.01)
    assert rep["log"]["complete"] is False and rep["log"]["recovery"]["chunks"] == 2
    assert rep["log"]["recovery"]["cut_chunk"] is True
    assert f"partial log: {k} of 300 steps" in err
    text = run_formation("report", cut)
    assert text.returncode == 0 and f"partial log: {k} of 300 steps" in text.stdout
    # the metrics are those of the same run cut to its first k steps
    from world import metrics, scenario, simulator

    sc = scenario.load(TWO, ["scenario.duration=3"])
    ref = metrics.summarize(logrecover.truncate(simulator.simulate(sc), k), sc)
    for key in METRICS:
        assert rep[key] == ref[key], key
    rc, err = replay(cut)
    assert rc == 0 and f"partial log: {k} of 300 steps" in err


def test_a_log_missing_its_last_20_bytes_recovers_every_step(sim_log, tmp_path):
    cut = tmp_path / "m20.mcap"
    cut.write_bytes(sim_log.read_bytes()[:-20])
    rec = logrecover.scan(cut)
    summary, msgs, _, _ = whole(sim_log)
    assert not rec.complete and rec.method == "stream" and rec.messages == len(msgs)
    assert rec.expected_messages == summary.statistics.message_count  # read on to the summary
    assert recovered(rec) == msgs
    rep, err = report(cut)
    assert rep["steps"] == 300 and rep["log"]["partial"] is None
    assert rep["log"]["complete"] is False and "Footer" in err and "partial log" not in err
    whole_rep, _ = report(sim_log)
    for key in METRICS:
        assert rep[key] == whole_rep[key], key
    rc, err = replay(cut)
    assert rc == 0 and "published 2101 messages" in err


def test_a_cut_log_is_rewritten_complete_and_indexed(sim_log, tmp_path):
    data = sim_log.read_bytes()
    c = chunks_of(sim_log)
    cut, fixed = tmp_path / "cut.mcap", tmp_path / "fixed.mcap"
    cut.write_bytes(data[:c[3].chunk_start_offset - 5])  # three chunks whole
    r = run_formation("recover", cut, "--out", fixed)
    assert r.returncode == 0, r.stderr
    assert "complete and indexed" in r.stdout
    summary, msgs, meta, atts = whole(fixed)
    _, _, meta0, atts0 = whole(sim_log)
    first3 = [m for ci in c[:3] for m in chunk_messages(sim_log, ci)]
    # every message, byte for byte, in its order, with its times (every step is there: no
    # note that the log is partial)
    assert msgs == first3 and "PARTIAL" not in r.stdout
    assert summary.statistics.message_count == len(msgs) and len(summary.chunk_indexes) == 3
    assert all(ci.message_index_offsets for ci in summary.chunk_indexes)
    assert meta["formation-lab"] == meta0["formation-lab"]
    assert json.loads(meta[logrecover.RECOVERY_META]["source_complete"]) is False
    assert atts == atts0
    assert logrecover.scan(fixed).complete
    node_check(fixed)
    # an existing file is left alone unless --overwrite
    before = fixed.read_bytes()
    one_line_error(run_formation("recover", cut, "--out", fixed), "--overwrite")
    assert fixed.read_bytes() == before
    r = run_formation("recover", cut, "--out", fixed, "--overwrite", "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["messages"] == len(msgs)
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not mcap at all")
    one_line_error(run_formation("recover", bad, "--out", tmp_path / "x.mcap"),
                   "not an MCAP file")
    one_line_error(run_formation("recover", tmp_path / "missing.mcap", "--out",
                                 tmp_path / "x.mcap"), "cannot open")


def test_a_recovered_partial_log_says_so_where_a_user_looks(sim_log, tmp_path):
    """Issue 25: `formation recover` says how much of the run a partial log holds, writes the
    run's layout beside the recovered file (its 3D panel's title says it), and the file itself
    starts with that warning on /events (the layout's events panel, or any Log panel)."""
    from mcap_protobuf.decoder import DecoderFactory

    c = chunks_of(sim_log)
    cut, fixed = tmp_path / "cut.mcap", tmp_path / "fixed.mcap"
    cut.write_bytes(sim_log.read_bytes()[:c[2].chunk_start_offset - 5])  # two chunks whole
    r = run_formation("recover", cut, "--out", fixed)
    assert r.returncode == 0, r.stderr
    held = max(logrecover.state_steps(logrecover.scan(fixed))) * 0.01
    assert 0 < held < 2.5
    line = f"PARTIAL LOG: it holds {held:.1f} of the run's 3 s"
    assert f"recover: {line}" in r.stdout
    beside = tmp_path / "fixed.layout.json"
    assert f"layout written to {beside}" in r.stdout
    title = json.loads(beside.read_text())["configById"]["3D!formation"]["foxglovePanelTitle"]
    assert title.startswith(f"PARTIAL LOG: {held:.1f} of 3 s")
    origin = logread.time_origin_ns(logread.open_log(fixed).meta)
    with open(fixed, "rb") as f:
        first = next(make_reader(f, decoder_factories=[DecoderFactory()])
                     .iter_decoded_messages(topics=["/events"], log_time_order=True))
    with open(fixed, "rb") as f:
        *_, (_, _, end, last) = make_reader(f, decoder_factories=[DecoderFactory()]) \
            .iter_decoded_messages(topics=["/events"], log_time_order=True)
    _, _, m, log = first
    assert m.log_time == origin and log.message.startswith(line) and log.level == 3  # WARNING
    assert end.log_time > origin and last.message == log.message  # and the last line too
    # a whole log recovered: no note, a layout that does not say partial
    r = run_formation("recover", sim_log, "--out", tmp_path / "whole.mcap", "--json")
    assert r.returncode == 0 and "PARTIAL" not in r.stdout
    out = json.loads(r.stdout)
    assert out["held_s"] == out["duration_s"] == 3
    title = json.loads(Path(out["layout"]).read_text())["configById"]["3D!formation"]
    assert "PARTIAL" not in title["foxglovePanelTitle"]


# --- damage ----------------------------------------------------------------------------------


def _flip(data: bytes, at: int, n: int = 16) -> bytes:
    b = bytearray(data)
    for i in range(at, at + n):
        b[i] ^= 0xA5
    return bytes(b)


@pytest.mark.parametrize("footer", [True, False], ids=["indexed", "stream"])
def test_a_corrupt_chunk_is_skipped_and_the_rest_read(sim_log, tmp_path, footer):
    data = sim_log.read_bytes()
    c = chunks_of(sim_log)
    bad = _flip(data, c[1].chunk_start_offset + c[1].chunk_length // 2)  # inside its data
    if not footer:
        bad = bad[:data_end(sim_log)]
    path = tmp_path / "bad.mcap"
    path.write_bytes(bad)
    rec = logrecover.scan(path)
    _, msgs, _, _ = whole(sim_log)
    assert rec.method == ("indexed" if footer else "stream")
    assert rec.skipped_chunks == 1 and len(rec.chunks) == len(c) - 1
    assert any("corrupt Chunk" in p for p in rec.problems)
    # every message of the other chunks, and none of the corrupt one's
    assert recovered(rec) == [m for ci in c if ci is not c[1]
                              for m in chunk_messages(sim_log, ci)]
    assert len(recovered(rec)) == len(msgs) - len(chunk_messages(sim_log, c[1]))
    rep, err = report(path)
    assert rep["log"]["partial"]["steps"] < 100 and "corrupt Chunk" in err
    rc, err = replay(path)
    assert rc == 0 and "partial log" in err
    fixed = tmp_path / "fixed.mcap"
    assert run_formation("recover", path, "--out", fixed).returncode == 0
    msgs = whole(fixed)[1]
    notes = [m for m in msgs if m[4].find(b"PARTIAL LOG") >= 0]
    assert len(notes) == 2 and b"steps 0-99 of 300; 201 of 301 world states" in notes[0][4]
    assert [m for m in msgs if m not in notes] == recovered(rec)


def test_damage_anywhere_is_never_more_than_a_one_line_error(sim1, tmp_path):
    """Bytes flipped at random places (with and without the footer): reading for a report or a
    replay gives what it can, or the one-line LogError, and never anything else."""
    data = sim1.read_bytes()
    rnd = random.Random(11)
    path = tmp_path / "damaged.mcap"
    outcomes = set()
    for case in range(120):
        at = rnd.randrange(8, len(data) - 8)
        bad = _flip(data, at, rnd.choice([1, 4, 16]))
        path.write_bytes(bad if case % 2 else bad[:rnd.randrange(at, len(data))])
        try:
            log = logread.open_log(path)
            sum(1 for _ in logread.wire_messages(log))
            logread.warnings(log)
            traj = logread.trajectory(log)
            outcomes.add("read")
            assert traj.steps == (logread.partial(log) or {"steps": 100})["steps"]
        except logread.LogError as exc:
            assert "\n" not in str(exc) and str(path) in str(exc)
            outcomes.add("refused")
    assert "read" in outcomes


def test_a_chunk_with_a_broken_length_is_passed_over(sim_log, tmp_path):
    """A length field that makes a chunk run past the end of the file, in a file with no
    footer: the reader looks for the next sound chunk and goes on from there."""
    data = sim_log.read_bytes()
    c = chunks_of(sim_log)
    at = c[1].chunk_start_offset
    b = bytearray(data[:data_end(sim_log)])
    b[at + 1:at + 9] = struct.pack("<Q", 2**62)
    path = tmp_path / "len.mcap"
    path.write_bytes(bytes(b))
    rec = logrecover.scan(path)
    assert len(rec.chunks) == len(c) - 1
    assert any(f"resumed at byte {c[2].chunk_start_offset}" in p for p in rec.problems)
    rep, _ = report(path)
    assert rep["log"]["partial"]["steps"] < 100


@pytest.mark.parametrize("footer", [True, False], ids=["indexed", "stream"])
@pytest.mark.parametrize("field", ["record length", "string length"])
def test_absurd_metadata_is_one_line(sim_log, tmp_path, field, footer):
    data = bytearray(sim_log.read_bytes())
    # the Metadata record follows the magic (8) and the Header record
    (header_len,) = struct.unpack_from("<Q", data, 9)
    meta_at = 8 + 9 + header_len
    assert data[meta_at] == 0x0C
    if field == "record length":
        data[meta_at + 1:meta_at + 9] = struct.pack("<Q", 2**63 - 1)
    else:
        data[meta_at + 9:meta_at + 13] = struct.pack("<I", 2**32 - 1)
    path = tmp_path / "meta.mcap"
    path.write_bytes(bytes(data if footer else data[:-20]))
    for cmd in ("report", "replay"):
        where = ["--listen", loopback(free_port())] if cmd == "replay" else []
        one_line_error(run_formation(cmd, path, *where), str(path), "metadata", "Metadata")
    rec = logrecover.scan(path)  # the rest of the file is still there
    assert rec.messages == whole(sim_log)[0].statistics.message_count
    assert rec.meta("formation-lab") is None


def test_a_chunk_claiming_absurd_sizes_is_skipped(sim_log, tmp_path):
    data = bytearray(sim_log.read_bytes())
    c = chunks_of(sim_log)
    at = c[2].chunk_start_offset + 9 + 16  # its uncompressed size
    data[at:at + 8] = struct.pack("<Q", 2**62)
    path = tmp_path / "big.mcap"
    path.write_bytes(bytes(data))
    rec = logrecover.scan(path)
    assert rec.skipped_chunks == 1 and any("claims" in p for p in rec.problems)
    rep, err = report(path)
    assert 100 <= rep["log"]["partial"]["steps"] < 300


@pytest.mark.parametrize("footer", [True, False], ids=["indexed", "stream"])
def test_an_attachment_that_fails_its_crc_is_left_out(sim_log, tmp_path, footer):
    """mcap's reader skips an attachment's CRC: the scan checks it, and the rest is read."""
    data = bytearray(sim_log.read_bytes())
    with open(sim_log, "rb") as f:
        [ai] = make_reader(f).get_summary().attachment_indexes
    data[ai.offset + ai.length - 20] ^= 0xFF  # a byte of the scenario file it holds
    path = tmp_path / "att.mcap"
    path.write_bytes(bytes(data if footer else data[:data_end(sim_log)]))
    rec = logrecover.scan(path)
    assert rec.attachments == [] and rec.method == ("indexed" if footer else "stream")
    assert any("corrupt Attachment record (CRC mismatch)" in p for p in rec.problems)
    assert rec.messages == whole(sim_log)[0].statistics.message_count


def test_a_chunk_declaring_another_size_than_its_frame_is_skipped(sim_log, tmp_path):
    """Its uncompressed size one byte off: zstd would decompress by its frame's size and the
    CRC would hold; the size the chunk declares is checked against the frame before that."""
    data = bytearray(sim_log.read_bytes())
    c = chunks_of(sim_log)
    at = c[1].chunk_start_offset + 9 + 16  # its uncompressed size
    (size,) = struct.unpack_from("<Q", data, at)
    data[at:at + 8] = struct.pack("<Q", size + 1)
    path = tmp_path / "size.mcap"
    path.write_bytes(bytes(data))
    rec = logrecover.scan(path)
    assert rec.skipped_chunks == 1 and len(rec.chunks) == len(c) - 1
    assert any(f"decompresses to {size} bytes, not the {size + 1} it declares" in p
               for p in rec.problems)


def _with_scenario(src, dst, change) -> None:
    """A copy of a whole log (mcap's own reader and writer) with its scenario metadata
    changed by ``change(dict)``."""
    from mcap.writer import Writer

    with open(src, "rb") as f, open(dst, "wb") as out:
        r = make_reader(f)
        summary = r.get_summary()
        w = Writer(out)
        w.start()
        for m in r.iter_metadata():
            md = dict(m.metadata)
            if m.name == "formation-lab":
                d = json.loads(md["scenario"])
                change(d)
                md["scenario"] = json.dumps(d)
            w.add_metadata(m.name, md)
        sids = {i: w.register_schema(s.name, s.encoding, s.data)
                for i, s in summary.schemas.items()}
        cids = {i: w.register_channel(c.topic, c.message_encoding, sids[c.schema_id])
                for i, c in summary.channels.items()}
        for _, c, m in r.iter_messages(log_time_order=False):
            w.add_message(cids[c.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()


def test_metadata_that_does_not_fit_the_log(sim_log, tmp_path):
    """The metadata is not under any CRC: a scenario there that claims an absurd duration
    allocates nothing absurd, and one whose agents are not those of the messages is one line."""
    long = tmp_path / "long.mcap"
    _with_scenario(sim_log, long, lambda d: d["scenario"].update(duration=1e9))
    rep, err = report(long)
    assert rep["steps"] == 300 and rep["log"]["partial"] == {"steps": 300, "of": 10**11}

    def shift(d):
        for a in d["agents"]:
            a["id"] += 10
        for e in d["edges"]:
            e["from"] += 10
            e["to"] += 10

    other = tmp_path / "other.mcap"
    _with_scenario(sim_log, other, shift)
    one_line_error(run_formation("report", other), "does not fit the scenario")


def test_nothing_usable_is_one_line(tmp_path, sim_log):
    data = sim_log.read_bytes()
    c = chunks_of(sim_log)
    early = tmp_path / "early.mcap"
    early.write_bytes(data[:c[0].chunk_start_offset + 50])  # metadata, but not one chunk
    one_line_error(run_formation("report", early), "not one whole step")
    one_line_error(run_formation("replay", early, "--listen", loopback(free_port())),
                   "not one wire message")
    stub = tmp_path / "stub.mcap"
    stub.write_bytes(data[:12])  # the magic and part of a header
    one_line_error(run_formation("report", stub), "metadata")


def test_an_unchunked_mcap_is_read_record_by_record(tmp_path):
    """Not what the recorder writes, but MCAP all the same: messages outside chunks."""
    from mcap.writer import Writer

    path = tmp_path / "flat.mcap"
    with open(path, "wb") as f:
        w = Writer(f, use_chunking=False)
        w.start()
        sid = w.register_schema("s", "jsonschema", b"{}")
        cid = w.register_channel("/t", "json", sid)
        for i in range(50):
            w.add_message(cid, log_time=i, data=b'{"i": %d}' % i, publish_time=i, sequence=i)
        w.finish()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-200])
    rec = logrecover.scan(cut)
    assert not rec.complete and 0 < rec.messages <= 50
    assert [m.sequence for _, _, m in rec.iter_messages()] == list(range(rec.messages))
    fixed = tmp_path / "fixed.mcap"
    logrecover.rewrite(rec, fixed)
    assert len(whole(fixed)[1]) == rec.messages


# --- a recorder killed outright in a real launch ---------------------------------------------


@pytest.mark.slow  # real processes, or a cut at hundreds of offsets
def test_sigkill_of_the_recorder_mid_launch(tmp_path):
    path = tmp_path / "kill.mcap"
    launcher = procs.start("launch", TWO, "--record", path, "--json")
    try:
        found = procs.run_processes(launcher, 2)
        recorder = procs.wait_for(
            lambda: next((p for p in procs.children(launcher.pid)
                          if "record" in procs.cmdline(p)), None), 30, "the recorder")
        reached = procs.wait_step(found, min_step=1500)
        os.kill(recorder, signal.SIGKILL)
        out, err = launcher.communicate(timeout=60)
    finally:
        procs.stop(launcher)
    # the run goes on without its recorder and completes; the exit status says the log failed
    assert launcher.returncode == 3, err
    assert "recorder" in err and "SIGKILL" in err
    assert "error" in json.loads(out)["log"]
    rec = logrecover.scan(path)
    assert not rec.complete and rec.method == "stream" and rec.chunks

    rep, warn = report(path)
    k = rep["log"]["partial"]["steps"]
    print(f"killed at step >= {reached}: the log holds {k} of 3000 steps, "
          f"{rec.messages} messages in {len(rec.chunks)} chunks; {rec.problems}")
    assert rep["log"]["partial"] == {"steps": k, "of": 3000}
    # Lost: the chunk the recorder held in memory (at most a second of sim time, 100 steps)
    # and whatever it had not yet taken from its queue when it was killed (more when the
    # machine is loaded). The file itself ends where the recorder last flushed.
    assert 100 <= k < 3000 and k <= reached + 100
    assert len(rec.problems) == 1 and "the file ends" in rec.problems[0]
    assert max(logrecover.state_steps(rec)) == k  # no state after the trajectory's end
    assert f"partial log: {k} of 3000 steps" in warn
    text = run_formation("report", path)
    assert text.returncode == 0 and f"partial log: {k} of 3000 steps" in text.stdout
    # a lockstep launch is the reference simulator bit for bit: so are its first k steps
    from world import metrics, scenario, simulator

    sc = scenario.load(TWO)
    ref = metrics.summarize(logrecover.truncate(simulator.simulate(sc), k), sc)
    for key in METRICS:
        assert rep[key] == ref[key], key
    rc, err = replay(path)
    assert rc == 0 and "partial log" in err

    fixed = tmp_path / "fixed.mcap"
    r = run_formation("recover", path, "--out", fixed)
    assert r.returncode == 0, r.stderr
    assert f"PARTIAL LOG: it holds {k * 0.01:.1f} of the run's 30 s" in r.stdout
    summary, msgs, meta, atts = whole(fixed)  # indexed, CRCs checked
    assert summary.statistics.message_count == len(msgs) == rec.messages + 2  # and the notes
    assert len(summary.chunk_indexes) == len(rec.chunks) + 2
    assert meta["formation-lab"]["run"] == found["run"] and atts
    old = recovered(rec)
    notes = [m for m in msgs if m not in old]
    assert len(notes) == 2 and {n[0] for n in notes} == {"/events"}
    assert [m for m in msgs if m not in notes] == old
    layout = json.loads(fixed.with_name("fixed.layout.json").read_text())  # written beside it
    assert layout["configById"]["3D!formation"]["foxglovePanelTitle"].startswith(
        f"PARTIAL LOG: {k * 0.01:.1f} of 30 s")
    fixed_rep, _ = report(fixed)
    assert fixed_rep["log"]["complete"] is True and fixed_rep["log"]["partial"] == {
        "steps": k, "of": 3000}
    for key in METRICS:
        assert fixed_rep[key] == rep[key], key
    node_check(fixed)
