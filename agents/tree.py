"""The EPOS tree: agents ordered by descending index, children ``L[c*p+1 .. c*p+c]``.

The same function serves the in-memory bus (indices 0..N-1) and the mesh (sorted agent
ids), so both buses build the identical tree and child order, which fixes the bit order
of the approval combinations.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class TreeNode:
    """One agent's place in the tree: its parent (None at the root) and ordered children."""

    agent: int
    parent: int | None
    children: tuple[int, ...]

    @property
    def is_root(self) -> bool:
        return self.parent is None

    @property
    def is_leaf(self) -> bool:
        return not self.children


def build_tree(members: Sequence[int], num_children: int = 2) -> dict[int, TreeNode]:
    """Place ``members`` in a balanced ``num_children``-ary tree, root = highest member."""
    if num_children < 1:
        raise ValueError(f"num_children must be at least 1, got {num_children}")
    order = sorted(set(members), reverse=True)
    if len(order) != len(members):
        raise ValueError("tree members must be distinct")
    parents: dict[int, int | None] = {order[0]: None} if order else {}
    children: dict[int, list[int]] = {m: [] for m in order}
    for position, member in enumerate(order):
        first = num_children * position + 1
        for child in order[first : first + num_children]:
            children[member].append(child)
            parents[child] = member
    return {m: TreeNode(m, parents[m], tuple(children[m])) for m in order}


def subtree_size(tree: dict[int, TreeNode], agent: int) -> int:
    node = tree[agent]
    return 1 + sum(subtree_size(tree, c) for c in node.children)


def depth(tree: dict[int, TreeNode]) -> int:
    """Number of edges on the longest root-to-leaf path."""
    best = 0
    for node in tree.values():
        hops, cursor = 0, node
        while cursor.parent is not None:
            hops += 1
            cursor = tree[cursor.parent]
        best = max(best, hops)
    return best
