"""Shortest tour from the base through a set of cells and back (exact, Held-Karp).

Plans use 5 or 6 cells in the paper; Held-Karp is exact and costs O(2^k k^2), which stays
small up to the 12 cells the mission file allows. A drone re-planned in the air starts where
it hovers instead: the same search with an open start (``start``) and the base as the end.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence


def shortest_tour(
    base: int, cells: Sequence[int], distance: Callable[[int, int], float], start: int | None = None
) -> tuple[list[int], float]:
    """The visiting order (without the base) and length of the shortest start -> cells -> base path.

    ``start`` defaults to the base (a closed tour). A cell equal to ``start`` is sensed first,
    on the spot.
    """
    origin = base if start is None else start
    stops = [c for c in dict.fromkeys(cells) if c != origin] if origin in cells else list(dict.fromkeys(cells))
    k = len(stops)
    if k == 0:
        return ([origin] if origin in cells else []), distance(origin, base) if origin != base else 0.0
    dist = [[distance(a, b) for b in stops] for a in stops]
    from_start = [distance(origin, s) for s in stops]
    to_base = [distance(s, base) for s in stops]
    full = 1 << k
    inf = float("inf")
    best = [[inf] * k for _ in range(full)]
    parent = [[-1] * k for _ in range(full)]
    for j in range(k):
        best[1 << j][j] = from_start[j]
    for mask in range(1, full):
        row = best[mask]
        for last in range(k):
            here = row[last]
            if here == inf or not (mask >> last) & 1:
                continue
            for nxt in range(k):
                if (mask >> nxt) & 1:
                    continue
                grown = mask | (1 << nxt)
                candidate = here + dist[last][nxt]
                if candidate < best[grown][nxt]:
                    best[grown][nxt] = candidate
                    parent[grown][nxt] = last
    last_mask = full - 1
    length, last = min((best[last_mask][j] + to_base[j], j) for j in range(k))
    order = []
    mask = last_mask
    while last != -1:
        order.append(stops[last])
        previous = parent[mask][last]
        mask ^= 1 << last
        last = previous
    order.reverse()
    if origin in cells:
        order.insert(0, origin)  # sensing the cell it starts from costs no travel: do it first
    return order, length
