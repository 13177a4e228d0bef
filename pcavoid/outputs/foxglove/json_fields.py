"""Numbers as JSON text, a whole batch at a time: the decision records' fields.

Every number is a fixed-width field (right-aligned: JSON allows spaces before a value), so that
one configuration's records of a batch all have one width and are filled as one uint8 array
(:class:`RecordRows`). Fixed point (:func:`fixed_fields`, :func:`json_arrays`: P and Q to
:data:`PQ_DECIMALS` decimals, ranges to :data:`R_DECIMALS`), or the 17 significant digits that
read back as the same double (:func:`number_fields`); NaN and infinities are ``null``. The
digits come from lookup tables of four-byte words, not from ``repr`` per number.
"""

from __future__ import annotations

import math
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

_WIDTH: Final = 24  # sign, 17 digits with the point, "e", the exponent's sign and 3 digits
_EXACT: Final = np.finfo(np.longdouble).nmant >= 63  # x86's 80-bit long double: the fast path
_POW_BIAS: Final = 400
_POW10: Final = np.power(np.longdouble(10), np.arange(-_POW_BIAS, _POW_BIAS, dtype=np.longdouble))
R_DECIMALS: Final = 4  # the records' ranges ``r``: metres to 0.1 mm
PQ_DECIMALS: Final = 9  # the records' ``p`` and ``q`` (in [0, 1]): to 1e-9
HEADING_DECIMALS: Final = 3  # ``heading_deg``: to 0.001 degree
SPACE: Final = 32
_NULL: Final = np.frombuffer(b"null", np.uint8)


def _words(texts: list[str]) -> NDArray[np.uint32]:
    words: NDArray[np.uint32] = np.frombuffer("".join(texts).encode(), np.uint32).copy()
    return words


_GROUP4: Final = _words([f"{i:04d}" for i in range(10_000)])
_GROUP3E: Final = _words([f"{i:03d}e" for i in range(1000)])
_LEAD: Final = _words([f"{sign}{i // 10}.{i % 10}" for sign in " -" for i in range(100)])
_EXPONENT: Final = _words([f"{'-' if i < 0 else '+'}{abs(i):03d}" for i in range(-999, 1000)])
_NULL_WORDS: Final = _words(["null".rjust(_WIDTH)])


def number_fields(values: NDArray[np.float64]) -> NDArray[np.uint8]:
    """Each number of ``values`` (any shape) as a JSON number of :data:`_WIDTH` characters (uint8,
    shape (..., width)), e.g. `` 1.2345678901234567e-005``: 17 significant digits, correctly
    rounded (in 64-bit long double arithmetic, whose error is far below the last digit), so the
    text reads back as the same double. NaN and infinities are a right-aligned ``null``."""
    v = np.asarray(values, dtype=np.float64)
    if not _EXACT:  # a platform without an extended long double: the slow, plain way
        texts = [(repr(x) if math.isfinite(x) else "null").rjust(_WIDTH) for x in v.reshape(-1).tolist()]
        return np.frombuffer("".join(texts).encode(), np.uint8).reshape(*v.shape, _WIDTH)
    finite = np.isfinite(v)
    a = np.abs(np.where(finite, v, 1.0))
    zero = a == 0
    a[zero] = 1.0
    e = np.floor(np.log10(a)).astype(np.int64)
    x = a.astype(np.longdouble)

    def digits(e: NDArray[np.int64]) -> NDArray[np.int64]:
        exact: NDArray[np.int64] = np.rint(x * _POW10[16 - e + _POW_BIAS]).astype(np.int64)
        return exact

    d = digits(e)
    for _ in range(2):  # log10's floor may be one off next to a power of ten
        off = (d >= 10**17).astype(np.int64) - (d < 10**16)
        if not off.any():
            break
        e += off
        d = digits(e)
    d[zero], e[zero] = 0, 0
    # four-byte words (uint32 lookups): [sign d0 . d1] [d2-d5] [d6-d9] [d10-d13] [d14-d16 e] [sign e]
    words = np.empty((*v.shape, _WIDTH // 4), np.uint32)
    top, rest = np.divmod(d, 10**15)
    words[..., 0] = _LEAD[top + np.where(v < 0, 100, 0)]
    words[..., 1] = _GROUP4[rest // 10**11]
    mid = rest % 10**11
    words[..., 2] = _GROUP4[mid // 10**7]
    low = mid % 10**7
    words[..., 3] = _GROUP4[low // 1000]
    words[..., 4] = _GROUP3E[low % 1000]
    words[..., 5] = _EXPONENT[e + 999]
    words[~finite] = _NULL_WORDS
    out: NDArray[np.uint8] = words.view(np.uint8)
    return out


_PAIRS: Final = np.frombuffer("".join(f"{i:02d}" for i in range(100)).encode(), np.uint16)


def _digits(n: NDArray[np.int64], count: int) -> NDArray[np.uint8]:
    """The last ``count`` decimal digits of each of ``n`` (>= 0) as ASCII: uint8 (..., count)."""
    pairs = np.empty((*n.shape, (count + 1) // 2), np.uint16)
    rest: NDArray[Any] = n.astype(np.uint32) if count <= 9 else n  # 32-bit division: faster
    for k in range(pairs.shape[-1] - 1, -1, -1):  # two digits at a time, from the right
        rest, low = np.divmod(rest, 100)
        pairs[..., k] = _PAIRS[low]
    text: NDArray[np.uint8] = pairs.view(np.uint8)
    return text[..., text.shape[-1] - count :]


def decimal_fields(scaled: NDArray[np.int64], null: NDArray[np.bool_], decimals: int) -> NDArray[np.uint8]:
    """``scaled / 10**decimals`` as right-aligned JSON numbers with exactly ``decimals`` decimals
    (an integer when 0), all of one width, e.g. `` 0.012345679``; ``null`` where ``null``."""
    null = np.asarray(null, np.bool_)
    n = np.abs(np.where(null, 0, scaled)).astype(np.int64)
    neg = (scaled < 0) & ~null
    unit = 10**decimals
    whole = n // unit
    kdig = len(str(int(whole.max(initial=0))))
    nd = np.ones(n.shape, np.int64)  # digits of the integer part
    for k in range(1, kdig):
        nd += whole >= 10**k
    sign = int(neg.any())
    point = 1 if decimals else 0
    width = max(4 if null.any() else 1, sign + kdig + point + decimals)
    digits = _digits(n, kdig + decimals)
    out = np.full((*n.shape, width), SPACE, np.uint8)
    end = width - decimals - point  # just after the integer part
    out[..., end - kdig : end] = digits[..., :kdig]
    if decimals:
        out[..., end] = ord(".")
        out[..., end + 1 :] = digits[..., kdig:]
    if kdig > 1:  # leading zeros of the integer part as spaces
        lead = out[..., end - kdig : end - 1]
        lead[np.arange(kdig - 1) < (kdig - nd)[..., None]] = SPACE
    if sign:
        at = [*np.nonzero(neg), end - nd[neg] - 1]
        out[tuple(at)] = ord("-")
    if null.any():
        out[null] = SPACE  # the zero written there, its point and decimals
        out[null, width - 4 :] = _NULL
    return out


def fixed_fields(values: NDArray[np.float64], decimals: int) -> NDArray[np.uint8]:
    """Each number of ``values`` (any shape) rounded to ``decimals`` decimals, as right-aligned
    JSON numbers of one width (uint8, shape (..., width)); NaN and infinities are ``null``. Numbers
    too large for 64-bit fixed point are written exactly instead (:func:`number_fields`)."""
    v = np.asarray(values, np.float64)
    finite = np.isfinite(v)
    with np.errstate(over="ignore"):  # too large: written exactly, below
        scaled = np.rint(np.where(finite, v, 0.0) * 10.0**decimals)
    if np.abs(scaled).max(initial=0.0) >= 9e18:
        return number_fields(v)
    return decimal_fields(scaled.astype(np.int64), ~finite, decimals)


def int_fields(values: NDArray[np.int64], null: NDArray[np.bool_] | None = None) -> NDArray[np.uint8]:
    """Integers as right-aligned JSON numbers of one width (``null`` where ``null``)."""
    v = np.asarray(values, np.int64)
    return decimal_fields(v, np.zeros(v.shape, np.bool_) if null is None else null, 0)


def array_rows(fields: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """Fields (F, n, width) as one JSON array per row: uint8 (F, 1 + n * (width + 1))."""
    frames, n, width = fields.shape
    if n == 0:
        return np.broadcast_to(np.frombuffer(b"[]", np.uint8), (frames, 2))
    line = np.empty((frames, 1 + n * (width + 1)), np.uint8)
    line[:, 0] = ord("[")
    cells = line[:, 1:].reshape(frames, n, width + 1)
    cells[..., :width] = fields
    cells[..., width] = ord(",")
    line[:, -1] = ord("]")
    return line


_GROUP3C: Final = _words([f"{i:03d}," for i in range(1000)])
#: The first four bytes of a number in [0, 10) to 9 decimals (``0.12``), in [0, 100) to 4 (`` 7.1``).
_LEAD_FIXED: Final = {
    9: _words([f"{i // 100}.{i % 100:02d}" for i in range(1000)]),
    4: _words([f"{i // 10:2d}.{i % 10}" for i in range(1000)]),
}
_NULL_FIXED: Final = {9: _words(["null,".rjust(12)]), 4: _words(["null,".rjust(8)])}


def json_arrays(values: NDArray[np.float64], decimals: int) -> NDArray[np.uint8]:
    """Each row of ``values`` (F, n) as a JSON array of its numbers rounded to ``decimals``
    decimals (NaN and infinities ``null``): uint8 (F, width), one width; the same text as
    ``array_rows(fixed_fields(values, decimals))`` but for where the spaces are. P and Q (in
    [0, 10) to 9 decimals) and ranges (in [0, 100) to 4) take a fast path, three or two uint32
    words per number from lookup tables."""
    v = np.asarray(values, np.float64)
    frames, n = v.shape
    lead = _LEAD_FIXED.get(decimals)
    finite = np.isfinite(v)
    unit = 10**decimals
    with np.errstate(over="ignore", invalid="ignore"):
        scaled = np.rint(np.where(finite, v, 0.0) * float(unit))
    top = 10 if decimals == 9 else 100
    if lead is None or n == 0 or not (scaled.min() >= 0.0 and scaled.max() < top * unit):
        return array_rows(fixed_fields(v, decimals))
    whole, frac = np.divmod(scaled.astype(np.int64), unit)
    frac32 = frac.astype(np.uint32)
    words = np.empty((frames, 1 + n * (3 if decimals == 9 else 2)), np.uint32)
    cells = words[:, 1:].reshape(frames, n, -1)
    if decimals == 9:
        high, low = np.divmod(frac32, np.uint32(10**7))
        cells[..., 0] = lead[whole * 100 + high]
        mid, last = np.divmod(low, np.uint32(1000))
        cells[..., 1] = _GROUP4[mid]
        cells[..., 2] = _GROUP3C[last]
    else:
        high, last = np.divmod(frac32, np.uint32(1000))
        cells[..., 0] = lead[whole * 10 + high]
        cells[..., 1] = _GROUP3C[last]
    if not finite.all():
        cells[~finite] = _NULL_FIXED[decimals]
    out: NDArray[np.uint8] = words.view(np.uint8).reshape(frames, -1)[:, 3:]
    out[:, 0] = ord("[")
    out[:, -1] = ord("]")
    return out


def as_text(rows: NDArray[np.uint8]) -> list[str]:
    """Rows of a uint8 array as text (for tests)."""
    return [bytes(r).decode() for r in rows]


class RecordRows:
    """Fixed-width JSON records of one batch, built field by field: (F, width) uint8."""

    def __init__(self, frames: int) -> None:
        self.frames = frames
        self.parts: list[NDArray[np.uint8]] = []

    def text(self, data: bytes) -> None:
        self.parts.append(np.broadcast_to(np.frombuffer(data, np.uint8), (self.frames, len(data))))

    def field(self, rows: NDArray[np.uint8]) -> None:
        self.parts.append(rows.reshape(self.frames, -1))

    def build(self) -> NDArray[np.uint8]:
        out = np.empty((self.frames, sum(p.shape[1] for p in self.parts)), np.uint8)
        col = 0
        for part in self.parts:
            out[:, col : col + part.shape[1]] = part
            col += part.shape[1]
        return out
