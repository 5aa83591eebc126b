"""The reader's Message and Message Index records (``links.logread.chunks``: arrays over the
spec's fixed fields) against the official ``mcap`` library's own parsers, record by record.

The oracle is the library: ``breakup_chunk`` of each Chunk record, ``MessageIndex.read`` of each
message index, ``make_reader(...).iter_messages`` for a whole log and ``StreamReader`` for a
killed one. Logs vary under hypothesis: compression (none, lz4, zstd), chunk size (one message
a chunk to all in one), channels that appear mid-log (schema and channel records inside
chunks), log times out of order and tied, empty and large messages; a killed log is the same
file cut at a random byte.
"""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, MessageIndex
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from links.errors import LogFormatError
from links.logread import open_log
from links.logread.chunks import (
    _ChunkRef,
    _decompress,
    _index_entries,
    _message_fields,
    _message_offsets,
)

_COMPRESSION = {
    "none": CompressionType.NONE,
    "lz4": CompressionType.LZ4,
    "zstd": CompressionType.ZSTD,
}

# Large messages (over a small chunk size) are made from a size and a seed, not drawn byte by
# byte (hypothesis caps the entropy of one example).
_big = st.tuples(st.integers(3000, 9000), st.integers(0, 2**32 - 1)).map(
    lambda a: (a[1].to_bytes(4, "little") * (a[0] // 4 + 1))[: a[0]]
)
_message = st.tuples(
    st.integers(0, 4),  # channel number: channels are registered when first used
    st.one_of(st.integers(0, 5), st.integers(0, 2**40)),  # log time: any order, some tied
    st.one_of(st.binary(max_size=40), _big),
    st.integers(0, 2**32 - 1),  # sequence
)


def _write(path: Path, compression: str, chunk_size: int, msgs: list[tuple[int, int, bytes, int]]):
    with open(path, "wb") as f:
        w = Writer(f, compression=_COMPRESSION[compression], chunk_size=chunk_size)
        w.start(profile="", library="test")
        channels: dict[int, int] = {}
        for k, t, data, seq in msgs:
            if k not in channels:  # registered mid-log: the records land inside a chunk
                sid = w.register_schema(f"s{k}", "jsonschema", b"{}")
                channels[k] = w.register_channel(f"/c{k}", "json", sid)
            w.add_message(channels[k], log_time=t, publish_time=t + 1, data=data, sequence=seq)
        w.finish()


def _chunks(path: Path) -> list[tuple[Chunk, dict[int, int], int]]:
    """(chunk record, message index offsets, chunk's file offset) of every chunk, via the
    library's summary."""
    out = []
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        for ci in summary.chunk_indexes:
            f.seek(ci.chunk_start_offset + 1 + 8)
            out.append((Chunk.read(ReadDataStream(f)), dict(ci.message_index_offsets), ci))
    return out


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    msgs=st.lists(_message, min_size=1, max_size=60),
    compression=st.sampled_from(sorted(_COMPRESSION)),
    chunk_size=st.sampled_from([1, 200, 4096, 1 << 20]),
    cut=st.floats(0.05, 0.999),
)
def test_records_equal_the_mcap_library_record_by_record(
    tmp_path: Path, msgs: list[tuple[int, int, bytes, int]], compression: str, chunk_size: int,
    cut: float,
) -> None:  # fmt: skip
    path = tmp_path / "log.mcap"
    _write(path, compression, chunk_size, msgs)

    # Each chunk: the walk of its records and the fields read from them, as breakup_chunk.
    for chunk, index_offsets, ci in _chunks(path):
        buf = _decompress(chunk, path)
        ref_msgs = [r for r in breakup_chunk(chunk) if isinstance(r, Message)]
        offs = _message_offsets(buf, path)
        cids, times, starts, ends = _message_fields(buf, offs, path)
        got = [
            (c, t, buf[a:b])
            for c, t, a, b in zip(
                cids.tolist(), times.tolist(), starts.tolist(), ends.tolist(), strict=True
            )
        ]
        assert got == [(m.channel_id, m.log_time, m.data) for m in ref_msgs]
        # Its message indexes: the library's MessageIndex.read of each.
        ref = _ChunkRef(
            ci.chunk_start_offset, ci.message_start_time, ci.message_end_time,
            frozenset(index_offsets), min(index_offsets.values()), ci.message_index_length,
            tuple(sorted(index_offsets.items())),
        )  # fmt: skip
        expect = []
        with open(path, "rb") as f:
            for cid, off in sorted(index_offsets.items()):
                f.seek(off)
                stream = ReadDataStream(f)
                assert stream.read1() == Opcode.MESSAGE_INDEX
                stream.read8()
                mi = MessageIndex.read(stream)
                expect += [(t, cid, o) for t, o in mi.records]
            t, c, o = _index_entries(f, ref, None, path)
        assert list(zip(t.tolist(), c.tolist(), o.tolist(), strict=True)) == expect
        # The indexed offsets point at those very records.
        assert sorted(o.tolist()) == sorted(offs.tolist())

    # The whole log, in log-time order (ties in file order), as the official reader gives it.
    with open(path, "rb") as f:
        ref_all = [
            (m.log_time, c.topic, m.data)
            for _s, c, m in make_reader(f).iter_messages(log_time_order=True)
        ]
    log = open_log(path)
    assert [(m.log_time_ns, m.topic, m.data) for m in log.iter_messages()] == ref_all
    lazy = [
        (int(t), log.topic_of(int(c)), d)
        for b in log.iter_batches(lazy=True)
        for t, c, d in zip(b.log_time_ns, b.channel_id, b.datas(list(range(len(b)))), strict=True)
    ]
    assert lazy == ref_all

    # Killed: the file cut at a random byte. The official StreamReader's messages up to the
    # first incomplete record, in log-time order, are what the recovered log gives.
    data = path.read_bytes()
    killed = tmp_path / "killed.mcap"
    killed.write_bytes(data[: max(9, int(len(data) * cut))])
    ref_killed, topic = [], {}
    with open(killed, "rb") as f:
        try:
            for rec in StreamReader(f, validate_crcs=True).records:
                if isinstance(rec, Message):
                    ref_killed.append(rec)
                elif isinstance(rec, Channel):
                    topic[rec.id] = rec.topic
        except Exception:
            pass
    ref_killed.sort(key=lambda m: m.log_time)  # stable: ties stay in file order
    if not ref_killed:
        with pytest.raises(LogFormatError):
            open_log(killed)
        return
    rlog = open_log(killed)
    got_killed = [(m.log_time_ns, m.topic, m.data) for m in rlog.iter_messages()]
    assert got_killed == [(m.log_time, topic[m.channel_id], m.data) for m in ref_killed]


def _uncompressed_chunk(tmp_path: Path) -> bytes:
    path = tmp_path / "one.mcap"
    _write(path, "none", 1 << 20, [(0, 5, b"abc", 1), (1, 3, b"", 2), (0, 4, b"x" * 50, 3)])
    ((chunk, _idx, _ci),) = _chunks(path)
    return _decompress(chunk, path)


def test_a_cut_or_lying_record_is_one_line(tmp_path: Path) -> None:
    buf = _uncompressed_chunk(tmp_path)
    offs = _message_offsets(buf, None)
    assert len(offs) == 3
    with pytest.raises(LogFormatError, match="records are cut"):
        _message_offsets(buf[:-1], None)  # the last record runs past the chunk
    with pytest.raises(LogFormatError, match="records are cut"):
        _message_offsets(buf + b"\x05\x01", None)  # a length with fewer than 8 bytes
    short = bytearray(buf)
    short[offs[0] + 1 : offs[0] + 9] = (21).to_bytes(8, "little")  # shorter than its fields
    with pytest.raises(LogFormatError, match="record is cut"):
        _message_fields(bytes(short), offs[:1], None)
    with pytest.raises(LogFormatError, match="does not match"):
        _message_fields(buf, offs[:1] + 1, None)  # not at a Message record
    with pytest.raises(LogFormatError, match="does not match"):
        _message_fields(buf, offs[-1:] + len(buf), None)  # past the chunk


def test_a_cut_message_index_is_one_line(tmp_path: Path) -> None:
    path = tmp_path / "idx.mcap"
    _write(path, "none", 1 << 20, [(0, i, b"m%d" % i, i) for i in range(10)])
    ((_chunk, index_offsets, ci),) = _chunks(path)
    (off,) = index_offsets.values()
    ref = _ChunkRef(ci.chunk_start_offset, 0, 9, frozenset(index_offsets), off, 15 + 8, ((0, off),))
    with open(path, "rb") as f, pytest.raises(LogFormatError, match="message index is cut"):
        _index_entries(f, ref, None, path)  # the block ends inside the entries
    other = _ChunkRef(ci.chunk_start_offset, 0, 9, frozenset({7}), off, 200, ((7, off),))
    with open(path, "rb") as f, pytest.raises(LogFormatError, match="message index is cut"):
        _index_entries(f, other, None, path)  # the record names another channel
    bad = io.BytesIO(b"\x00" * 400)
    with pytest.raises(LogFormatError, match="message index is cut"):
        _index_entries(bad, _ChunkRef(0, 0, 9, frozenset({0}), 0, 100, ((0, 0),)), None, path)
