"""Java-compatible EPOS output files, so a run can be diffed against the Java EPOS."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from swarmsense.agents.javafmt import java_double
from swarmsense.agents.run import EposRun

OUTPUT_FILES = (
    "global-cost.csv",
    "selected-plans.csv",
    "local-cost.csv",
    "unfairness.csv",
    "global-complex-cost.csv",
    "global-response.csv",
    "termination.csv",
)


def _series_csv(path: Path, runs: Sequence[np.ndarray]) -> None:
    """``Iteration,Mean,Stdev,Run-0..``: one row per iteration, the runs side by side."""
    header = ["Iteration", "Mean", "Stdev"] + [f"Run-{r}" for r in range(len(runs))]
    lines = [",".join(header)]
    for t in range(len(runs[0])):
        values = np.array([run[t] for run in runs], dtype=np.float64)
        mean = float(np.cumsum(values)[-1] / len(values))
        stdev = float(np.sqrt(np.cumsum((values - mean) ** 2)[-1] / (len(values) - 1))) if len(values) > 1 else 0.0
        lines.append(",".join([str(t), java_double(mean), java_double(stdev)] + [java_double(v) for v in values]))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def write_outputs(folder: Path, runs: Sequence[EposRun]) -> list[Path]:
    """Write the seven Java output files for ``runs`` (one per simulation) into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    _series_csv(folder / "global-cost.csv", [r.global_cost for r in runs])
    _series_csv(folder / "local-cost.csv", [r.local_cost for r in runs])
    _series_csv(folder / "unfairness.csv", [r.unfairness for r in runs])
    _series_csv(folder / "global-complex-cost.csv", [r.complex_cost for r in runs])
    agents = runs[0].selections.shape[1]
    lines = [",".join(["Run", "Iteration"] + [f"agent-{a}" for a in range(agents)])]
    for index, run in enumerate(runs):
        for t, row in enumerate(run.selections.tolist()):
            lines.append(",".join([str(index), str(t)] + [str(v) for v in row]))
    (folder / "selected-plans.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")
    dims = runs[0].global_response.shape[1]
    lines = [",".join(["Run", "Iteration"] + [f"dim-{d}" for d in range(dims)])]
    for index, run in enumerate(runs):
        for t, row in enumerate(run.global_response.tolist()):
            lines.append(",".join([str(index), str(t)] + [java_double(v) for v in row]))
    (folder / "global-response.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")
    lines = ["Run,Terminal Iteration"] + [f"{i},{r.terminal_iteration}" for i, r in enumerate(runs)]
    (folder / "termination.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")
    return [folder / name for name in OUTPUT_FILES]
