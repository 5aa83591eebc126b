"""links.dense: encoded arrays round-trip exactly at their dtype, and reject malformed input."""

from __future__ import annotations

import base64
import json
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from links import dense


@settings(max_examples=60, deadline=None)
@given(
    arr=hnp.arrays(
        np.float64,
        hnp.array_shapes(min_dims=1, max_dims=2, min_side=0, max_side=40),
        elements=st.floats(-1e6, 1e6, allow_nan=False),
    ),
    dtype=st.sampled_from(["<f8", "<f4"]),
    order=st.sampled_from(["C", "F"]),
    shuffle=st.booleans(),
)
def test_round_trip_is_numpy_cast(arr, dtype: str, order: str, shuffle: bool) -> None:
    obj = json.loads(json.dumps(dense.encode(arr, dtype, order=order, shuffle=shuffle)))
    back = dense.decode(obj)
    assert back.shape == arr.shape and back.dtype == np.dtype(dtype)
    np.testing.assert_array_equal(back, arr.astype(dtype))  # numpy's cast is the oracle
    np.testing.assert_array_equal(dense.as_array(obj), arr.astype(dtype).astype(np.float64))
    if arr.size:  # an empty (0, 0) list is just [] in JSON
        np.testing.assert_array_equal(dense.as_array(arr.tolist()), arr)


def test_layout_is_the_documented_one() -> None:
    a = np.arange(6, dtype=np.float64).reshape(3, 2) + 0.5
    obj = dense.encode(a, "<f8", order="F", shuffle=False)
    raw = zlib.decompress(base64.b64decode(obj["data"]))
    # column after column, little-endian float64: 0.5 2.5 4.5 1.5 3.5 5.5
    assert np.frombuffer(raw, "<f8").tolist() == [0.5, 2.5, 4.5, 1.5, 3.5, 5.5]
    assert obj["shape"] == [3, 2] and obj["order"] == "F" and obj["compression"] == "zlib"
    int_obj = dense.encode(np.array([1, 2, 3]), "<i8")
    assert dense.decode(int_obj).tolist() == [1, 2, 3]


def test_a_compressed_bomb_is_bounded() -> None:
    obj = dense.encode(np.zeros(4), "<f8")
    obj["data"] = base64.b64encode(zlib.compress(b"\0" * 50_000_000)).decode()
    with pytest.raises(ValueError, match="bytes"):
        dense.decode(obj)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"dtype": "<f2"}, "dtype"),
        ({"dtype": 4}, "dtype"),
        ({"shape": [-1]}, "shape"),
        ({"shape": [True]}, "shape"),
        ({"order": "X"}, "order"),
        ({"filter": "delta"}, "filter"),
        ({"compression": "gzip"}, "compression"),
        ({"data": 5}, "base64"),
        ({"data": "not base64!"}, "base64"),
        ({"shape": [5]}, "bytes"),
    ],
)
def test_malformed_objects_are_value_errors(change: dict, match: str) -> None:
    obj = {**dense.encode(np.arange(4.0), "<f8"), **change}
    with pytest.raises(ValueError, match=match):
        dense.decode(obj)
    assert not dense.is_encoded([1, 2]) and dense.is_encoded(obj)
