"""Java's ``Double.toString`` layout, so CSV files diff cleanly against the Java EPOS.

Digits are the shortest that round-trip (as Python's ``repr`` and JDK 19+ both pick);
the layout is Java's: plain decimals for 1e-3 <= |x| < 1e7, otherwise ``d.dddE±n``,
always with at least one fractional digit.
"""

from __future__ import annotations

import math
from decimal import Decimal


def java_double(value: float) -> str:
    """Format ``value`` exactly as ``Double.toString(value)`` does."""
    value = float(value)
    if math.isnan(value):
        return "NaN"
    if math.isinf(value):
        return "Infinity" if value > 0 else "-Infinity"
    if value == 0.0:
        return "-0.0" if math.copysign(1.0, value) < 0 else "0.0"
    sign, digit_tuple, exponent = Decimal(repr(value)).as_tuple()
    digits = "".join(map(str, digit_tuple)).rstrip("0") or "0"
    # Position of the decimal point relative to the start of ``digits``.
    assert isinstance(exponent, int)  # (a finite float: not 'n', 'N' or 'F')
    point = len(digit_tuple) + exponent
    prefix = "-" if sign else ""
    magnitude = abs(value)
    if 1e-3 <= magnitude < 1e7:
        if point <= 0:
            text = "0." + "0" * (-point) + digits
        elif point >= len(digits):
            text = digits + "0" * (point - len(digits)) + ".0"
        else:
            text = digits[:point] + "." + digits[point:]
        return prefix + text
    fraction = digits[1:] or "0"
    return f"{prefix}{digits[0]}.{fraction}E{point - 1}"
