"""Reader and writer for the Java EPOS dataset formats.

* ``agent_<k>.plans``: one plan per line, ``score:v1,v2,...,vD`` (US decimals);
* ``*.target``: one comma-separated line, the goal signal.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from swarmsense.agents.javafmt import java_double


class DatasetError(ValueError):
    """A plans or target file that cannot be read, with the file and line named."""


def parse_plan_line(line: str, where: str) -> tuple[float, list[float]]:
    if ":" not in line:
        raise DatasetError(f"{where}: expected 'score:v1,v2,...', found {line[:60]!r}")
    score_text, values_text = line.split(":", 1)
    try:
        score = float(score_text)
        values = [float(v) for v in values_text.split(",") if v.strip()]
    except ValueError as exc:
        raise DatasetError(f"{where}: {exc}") from None
    return score, values


def read_plans(path: Path, num_plans: int | None = None, plan_dim: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Scores ``(M,)`` and plans ``(M, D)`` of one agent: the first ``num_plans`` lines, cropped to ``plan_dim``."""
    scores: list[float] = []
    rows: list[list[float]] = []
    with open(path, encoding="utf-8") as handle:
        for number, raw in enumerate(handle, start=1):
            line = raw.strip()
            if not line:
                continue
            if num_plans is not None and len(rows) >= num_plans:
                break
            score, values = parse_plan_line(line, f"{path}:{number}")
            if plan_dim is not None:
                if len(values) < plan_dim:
                    raise DatasetError(f"{path}:{number}: plan has {len(values)} values, planDim is {plan_dim}")
                values = values[:plan_dim]
            if rows and len(values) != len(rows[0]):
                raise DatasetError(f"{path}:{number}: plan has {len(values)} values, the first had {len(rows[0])}")
            scores.append(score)
            rows.append(values)
    if not rows:
        raise DatasetError(f"{path}: no plans")
    return np.array(scores, dtype=np.float64), np.array(rows, dtype=np.float64)


def write_plans(path: Path, scores: Sequence[float], plans: np.ndarray) -> None:
    """Write one agent's plans in the EPOS format (Java ``Double.toString`` decimals)."""
    lines = [
        java_double(score) + ":" + ",".join(java_double(v) for v in row)
        for score, row in zip(scores, np.asarray(plans, dtype=np.float64).tolist(), strict=True)
    ]
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


def read_target(path: Path, plan_dim: int | None = None) -> np.ndarray:
    """The first line of a ``.target`` file, cropped to ``plan_dim``."""
    with open(path, encoding="utf-8") as handle:
        first = handle.readline().strip()
    try:
        values = [float(v) for v in first.split(",") if v.strip()]
    except ValueError as exc:
        raise DatasetError(f"{path}:1: {exc}") from None
    if plan_dim is not None:
        if len(values) < plan_dim:
            raise DatasetError(f"{path}: target has {len(values)} values, planDim is {plan_dim}")
        values = values[:plan_dim]
    return np.array(values, dtype=np.float64)


def write_target(path: Path, target: Sequence[float]) -> None:
    Path(path).write_text(",".join(java_double(v) for v in target) + "\n", encoding="utf-8")


def agent_plan_files(folder: Path, num_agents: int | None = None) -> list[Path]:
    """``agent_0.plans``, ``agent_1.plans``, ... as far as they exist (at most ``num_agents``)."""
    files = []
    index = 0
    while num_agents is None or index < num_agents:
        candidate = folder / f"agent_{index}.plans"
        if not candidate.is_file():
            break
        files.append(candidate)
        index += 1
    return files


def target_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix == ".target" and p.is_file())
