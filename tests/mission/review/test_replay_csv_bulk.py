"""The bulk CSV rows of json channels equal csv.writer over the flattened decoded message."""

from __future__ import annotations

import csv
import io
import json

from hypothesis import given, settings
from hypothesis import strategies as st

from links.replay.rows import _flatten, _JsonRows

_ENC = json.JSONEncoder(separators=(",", ":")).encode  # as links.log writes json messages

scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=6),
)
shape = st.dictionaries(
    st.sampled_from(["a", "b", "x_y", "q"]),
    st.one_of(scalars, st.lists(scalars, min_size=1, max_size=3)),
    min_size=1,
)


def _oracle(t: str, d: dict) -> str:
    flat: dict = {}
    _flatten("", {k: v for k, v in d.items() if k != "_raw"}, flat)
    buf = io.StringIO()
    csv.writer(buf).writerow([t, *flat.values()])
    return buf.getvalue()


@settings(max_examples=150, deadline=None)
@given(shape, st.lists(st.integers(0, 10**6), min_size=1, max_size=4), st.data())
def test_bulk_rows_equal_csv_writer_or_refuse(
    first: dict, ts: list[int], data: st.DataObject
) -> None:
    first = {**first, "_raw": "AAEC"}
    rows = _JsonRows.compile(first)
    # Later messages: same keys and list lengths, other values (any type at any leaf).
    msgs = [first]
    for _ in ts[1:]:
        m = {}
        for k, v in first.items():
            if k == "_raw":
                m[k] = "/w=="
            elif isinstance(v, list):
                m[k] = [data.draw(scalars) for _ in v]
            else:
                m[k] = data.draw(scalars)
        msgs.append(m)
    times = [f"{t * 1e-3:.9f}" for t in ts]
    if rows is None:
        return
    text = rows.rows(times, [_ENC(m).encode() for m in msgs])
    if text is None:  # refused: the caller writes these message by message
        return
    expected = "".join(_oracle(t, json.loads(_ENC(m))) for t, m in zip(times, msgs, strict=True))
    assert text.decode() == expected


def test_bulk_rows_take_the_common_logger_shapes() -> None:
    d = {
        "t_s": 1.5,
        "p": [1.0, -0.0, 2e-07],
        "mode": "OFFBOARD",
        "armed": True,
        "seq": None,
        "n": -3,
        "big": 1e300,
        "bad": float("nan"),
        "_raw": "AAEC",
    }
    rows = _JsonRows.compile(d)
    assert rows is not None
    text = rows.rows(["0.000000000", "1.000000000"], [_ENC(d).encode()] * 2)
    assert text is not None
    assert text.decode() == _oracle("0.000000000", d) + _oracle("1.000000000", d)
    assert rows.rows(["0.0"], [_ENC({**d, "p": [1.0]}).encode()]) is None  # other shape


def test_bulk_rows_of_runs_of_words() -> None:
    # Cells replaced by plain substitution: runs of the same word, at a line's end too.
    inf = float("inf")
    d = {
        "a": [True] * 5,
        "b": [None] * 4,
        "c": [False, True, False, False],
        "n": [float("nan")] * 3,
        "i": [inf, -inf, -inf, inf],
        "s": ["true", "null"],
        "z": None,
        "_raw": "AAEC",
    }
    rows = _JsonRows.compile(d)
    assert rows is not None
    text = rows.rows(["0.5", "1.5"], [_ENC(d).encode()] * 2)
    assert text is not None
    assert text.decode() == _oracle("0.5", d) + _oracle("1.5", d)
