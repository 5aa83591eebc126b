"""Dense numeric arrays inside JSON documents: base64 of little-endian bytes, with dtype and shape.

A long sampled series as a JSON list costs ~20 bytes per number as text and ~30 bytes per
number as Python floats once parsed; this object costs 4 or 8 bytes per number (less after
compression) and parses as one string::

    {"dtype": "<f4", "shape": [K, 3], "order": "F", "filter": "shuffle",
     "compression": "zlib", "data": "<base64>"}

* ``dtype``: ``<f4`` (float32), ``<f8`` (float64) or ``<i8`` (int64), little-endian.
* ``order``: ``"F"``: the bytes list column after column (each axis of a series together,
  which is what makes smooth series compress), ``"C"``: row after row.
* ``filter``: ``"shuffle"`` (optional): the bytes are regrouped by significance (all first
  bytes, then all second bytes, ...; HDF5's and Blosc's shuffle filter) before compression.
* ``compression``: ``"zlib"`` (optional, RFC 1950) or absent.

Pure numpy and the standard library; no I/O. :func:`decode` validates everything and raises
``ValueError`` with a one-line reason; :func:`as_array` also accepts a plain JSON list.
"""

from __future__ import annotations

import base64
import binascii
import math
import zlib
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["DTYPES", "as_array", "decode", "encode", "is_encoded"]

DTYPES: dict[str, np.dtype[Any]] = {
    "<f4": np.dtype("<f4"),
    "<f8": np.dtype("<f8"),
    "<i8": np.dtype("<i8"),
}


def is_encoded(value: Any) -> bool:
    """Whether ``value`` is an encoded array object (rather than a JSON list)."""
    return isinstance(value, dict) and "data" in value and "dtype" in value


def encode(
    array: Any, dtype: str = "<f8", *, order: str = "F", shuffle: bool = True, level: int = 3
) -> dict[str, Any]:
    """``array`` as an encoded object of ``dtype`` (values are cast: float32 rounds).

    ``level`` 3: after the shuffle, zlib levels above 3 gain ~15 % of size for twice the time.
    """
    if dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {sorted(DTYPES)}, got {dtype!r}")
    if order not in ("C", "F"):
        raise ValueError(f"order must be 'C' or 'F', got {order!r}")
    a = np.asarray(array).astype(DTYPES[dtype], copy=False)
    raw = a.tobytes(order="F" if order == "F" else "C")
    if shuffle and a.dtype.itemsize > 1 and a.size:
        raw = np.frombuffer(raw, np.uint8).reshape(a.size, a.dtype.itemsize).T.tobytes()
    out: dict[str, Any] = {"dtype": dtype, "shape": list(a.shape), "order": order}
    if shuffle:
        out["filter"] = "shuffle"
    out["compression"] = "zlib"
    out["data"] = base64.b64encode(zlib.compress(raw, level)).decode("ascii")
    return out


def decode(obj: Any) -> NDArray[Any]:
    """The array an encoded object holds (read-only, on memory of its own)."""
    if not is_encoded(obj):
        raise ValueError("not an encoded array (needs 'dtype', 'shape' and 'data')")
    dt = DTYPES.get(obj["dtype"]) if isinstance(obj["dtype"], str) else None
    if dt is None:
        raise ValueError(f"dtype must be one of {sorted(DTYPES)}, got {obj['dtype']!r}")
    shape = obj.get("shape")
    if not (
        isinstance(shape, list)
        and len(shape) <= 8
        and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape)
    ):
        raise ValueError(f"shape must be a list of non-negative integers, got {shape!r}")
    order = obj.get("order", "C")
    if order not in ("C", "F"):
        raise ValueError(f"order must be 'C' or 'F', got {order!r}")
    filt = obj.get("filter")
    if filt not in (None, "shuffle"):
        raise ValueError(f"filter must be 'shuffle' or absent, got {filt!r}")
    comp = obj.get("compression")
    if comp not in (None, "zlib"):
        raise ValueError(f"compression must be 'zlib' or absent, got {comp!r}")
    data = obj["data"]
    if not isinstance(data, str):
        raise ValueError("data must be a base64 string")
    count = math.prod(shape)
    nbytes = count * dt.itemsize
    try:
        raw = base64.b64decode(data, validate=True)
    except (binascii.Error, ValueError):
        raise ValueError("data is not valid base64") from None
    if comp == "zlib":
        d = zlib.decompressobj()
        try:
            # bounded: a corrupt or hostile stream cannot inflate beyond the declared size
            raw = d.decompress(raw, nbytes + 1)
        except zlib.error as err:
            raise ValueError(f"data is not a valid zlib stream ({err})") from None
    if len(raw) != nbytes:
        raise ValueError(f"data holds {len(raw)} bytes, shape {shape} of {dt.str} needs {nbytes}")
    if filt == "shuffle" and dt.itemsize > 1 and count:
        raw = np.frombuffer(raw, np.uint8).reshape(dt.itemsize, count).T.tobytes()
    return np.frombuffer(raw, dt).reshape(shape, order=order)


def as_array(value: Any, dtype: type = np.float64) -> NDArray[Any]:
    """A JSON list or an encoded object -> ndarray of ``dtype`` (ValueError/TypeError if not)."""
    if is_encoded(value):
        return np.asarray(decode(value), dtype=dtype)
    return np.asarray(value, dtype=dtype)
