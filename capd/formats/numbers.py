"""Numbers in the text formats (BVH, ASF/AMC), read strictly; no file handling.

Python's ``float`` and ``int`` take more than these formats allow: digits of any script
(``"١٢"``, ``"²"``), underscores (``"1_0"``), ``inf`` and ``nan``. A file is written by a tool in
ASCII decimal, so anything else is a problem in the file, reported as such, not a number read in.
"""

from __future__ import annotations

import re
import warnings

import numpy as np

from capd.frame import FloatArray

_DECIMAL = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?", re.ASCII)
_COUNT = re.compile(r"[0-9]{1,18}", re.ASCII)  # 18 digits: any count a file can mean fits in int64


def strict_float(word: str) -> float | None:
    """The finite number ``word`` states in ASCII decimal, or None."""
    if not _DECIMAL.fullmatch(word):
        return None
    value = float(word)
    return value if np.isfinite(value) else None


def strict_count(word: str) -> int | None:
    """The non-negative integer ``word`` states in ASCII digits, or None."""
    return int(word) if _COUNT.fullmatch(word) else None


def first_bad_number(words: list[str]) -> str | None:
    """The first of ``words`` that is not a finite ASCII decimal number, or None."""
    return next((word for word in words if strict_float(word) is None), None)


def whitespace_floats(text: str) -> FloatArray | None:
    """Every whitespace-separated number in ``text`` at C speed, or None when any word is not a
    finite decimal number (the caller then finds which, with ``first_bad_number``)."""
    if not text.strip():
        return np.zeros(0)  # numpy reads blank text as [-1.0]
    if not text.isascii():
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)  # numpy warns, not raises, on unmatched text
        try:
            values = np.fromstring(text, sep=" ")
        except (ValueError, DeprecationWarning):
            return None
    if not np.all(np.isfinite(values)):
        return None
    return values
