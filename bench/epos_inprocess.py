"""EPOS in-process on the in-memory bus: 1,000 agents x 16 plans x 100 dims x 40 iterations.

The Java EPOS takes about 7.5 s wall for this on a 2-core machine (JVM start included).
Plans are Gaussian like the Java ``gaussian`` dataset; global cost VAR, local cost INDEX.
Reports wall time of the EPOS phase (agent construction included), messages and peak RSS.

    python bench/epos_inprocess.py [--agents 1000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from swarmsense.agents.memory_bus import MemoryBus
from swarmsense.agents.params import EposParams
from swarmsense.agents.run import build_agents, collect


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=1000)
    parser.add_argument("--plans", type=int, default=16)
    parser.add_argument("--dims", type=int, default=100)
    parser.add_argument("--iterations", type=int, default=40)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    rng = np.random.default_rng(2026)
    plans = [rng.normal(size=(args.plans, args.dims)) for _ in range(args.agents)]
    scores = [np.zeros(args.plans) for _ in range(args.agents)]
    params = EposParams(num_iterations=args.iterations, num_children=2, global_cost="VAR", local_cost="INDEX")
    times = []
    for _ in range(args.repeat):
        started = time.perf_counter()
        agents, cost = build_agents(plans, scores, params)
        messages = MemoryBus(agents).run()
        elapsed = time.perf_counter() - started
        run = collect(agents, cost, params)
        times.append(elapsed)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        f"{args.agents} agents x {args.plans} plans x {args.dims} dims x {args.iterations} iterations: "
        f"best {min(times):.2f} s, median {statistics.median(times):.2f} s over {args.repeat} runs; "
        f"{messages} messages; global cost {run.global_cost[0]:.4f} -> {run.global_cost[-1]:.4f}; "
        f"peak RSS {peak_mb:.0f} MB"
    )


if __name__ == "__main__":
    main()
