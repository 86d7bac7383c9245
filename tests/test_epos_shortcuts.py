"""Where the agent computes less than Java does, it gets what Java gets, bit for bit.

``identical`` lets an agent reuse costs it computed for the same bits (its candidates did not
change, or every child re-sent its previous response); ``java_argmin`` is Java's scan, ties and
their random draws included (a draw skipped or added would shift every later tie of the run).
"""

from __future__ import annotations

import numpy as np

from swarmsense.agents.agent import identical, java_argmin
from swarmsense.agents.javarandom import JavaRandom


def test_a_tie_later_beaten_still_takes_its_draw():
    drawn, untouched = JavaRandom(7), JavaRandom(7)
    assert java_argmin([3.0, 3.0, 1.0], drawn) == 2
    assert drawn.next_long() == (lambda r: (r.next_double(), r.next_long())[1])(JavaRandom(7))
    assert java_argmin([3.0, 2.0, 1.0, float("nan")], untouched) == 2  # distinct costs draw nothing
    assert untouched.next_long() == JavaRandom(7).next_long()


def test_identical_means_the_same_bits():
    a = np.array([0.0, 1.5, np.nan])
    assert identical(a, a.copy())  # equal NaNs: the same bits give the same costs
    assert not identical(a, np.array([-0.0, 1.5, np.nan]))  # np.array_equal calls these equal
    one_ulp = a.copy()
    one_ulp[1] = np.nextafter(1.5, 2.0)
    assert not identical(a, one_ulp)
