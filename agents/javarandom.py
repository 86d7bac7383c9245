"""A bit-exact emulation of ``java.util.Random``.

EPOS breaks ties between equally good plans with a per-agent ``java.util.Random``.
Identical selections on drone-like plans (which tie often) need the identical
random stream, so this is the documented 48-bit linear congruential generator,
not a Python RNG with a similar distribution.
"""

from __future__ import annotations

_MULTIPLIER = 0x5DEECE66D
_ADDEND = 0xB
_MASK = (1 << 48) - 1
_DOUBLE_UNIT = 1.0 / (1 << 53)


def _to_signed(value: int, bits: int) -> int:
    """Interpret the low ``bits`` of ``value`` as a two's-complement integer."""
    value &= (1 << bits) - 1
    return value - (1 << bits) if value >> (bits - 1) else value


class JavaRandom:
    """``java.util.Random`` with the methods EPOS uses: ``next_long`` and ``next_double``."""

    __slots__ = ("_seed",)

    def __init__(self, seed: int) -> None:
        self._seed = (seed ^ _MULTIPLIER) & _MASK

    def _next(self, bits: int) -> int:
        self._seed = (self._seed * _MULTIPLIER + _ADDEND) & _MASK
        return _to_signed(self._seed >> (48 - bits), 32)

    def next_int(self) -> int:
        """``nextInt()``: a signed 32-bit value."""
        return self._next(32)

    def next_long(self) -> int:
        """``nextLong()``: ``(next(32) << 32) + next(32)`` wrapped to a signed 64-bit value."""
        high = self._next(32)
        low = self._next(32)
        return _to_signed((high << 32) + low, 64)

    def next_double(self) -> float:
        """``nextDouble()``: 53 random bits scaled into [0, 1).

        Both LCG steps are inlined: EPOS draws one per tie, and drone plans tie often.
        """
        first = (self._seed * _MULTIPLIER + _ADDEND) & _MASK
        second = (first * _MULTIPLIER + _ADDEND) & _MASK
        self._seed = second
        return (((first >> 22) << 27) + (second >> 21)) * _DOUBLE_UNIT


def agent_generators(count: int, experiment_seed: int = 0) -> list[JavaRandom]:
    """The tie-breaking generators of agents ``0..count-1`` as the Java EPOS makes them.

    One ``Random(experiment_seed)`` is created per experiment and agent ``k`` (created in
    index order) is seeded with its ``k``-th ``nextLong()``.
    """
    master = JavaRandom(experiment_seed)
    return [JavaRandom(master.next_long()) for _ in range(count)]
