"""Shared fixtures: the vendored EPOS datasets and the repository's example missions."""

from __future__ import annotations

import random
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(__file__).resolve().parent / "data"
EXAMPLES = ROOT / "examples"


@pytest.fixture
def datasets_root(tmp_path: Path) -> Path:
    """A working directory with ``datasets/gaussian`` in it, as the Java EPOS expects."""
    root = tmp_path / "work"
    shutil.copytree(DATA / "datasets", root / "datasets")
    return root


def write_conf(folder: Path, **keys: object) -> Path:
    """An ``epos.properties`` with the reference-run defaults, overridden by ``keys``."""
    settings = {
        "dataset": "gaussian",
        "numSimulations": 1,
        "numIterations": 40,
        "numAgents": 10,
        "numPlans": 16,
        "numChildren": 2,
        "planDim": 100,
        "shuffle": 0,
        "weightsString": '"0.0,0.0"',
        "globalCostFunction": "VAR",
        "scaling": "STD",
        "localCostFunction": "INDEX",
    }
    settings.update(keys)
    path = folder / "epos.properties"
    path.write_text("\n".join(f"{k} = {v}" for k, v in settings.items()) + "\n", encoding="utf-8")
    return path


def make_r4_dataset(root: Path) -> None:
    """``datasets/gaussian-r4``: gaussian agents 0..9 with scores from ``random.seed(12345)``, in file order."""
    source = root / "datasets" / "gaussian"
    target = root / "datasets" / "gaussian-r4"
    target.mkdir()
    rng = random.Random(12345)
    for agent in range(10):
        lines = (source / f"agent_{agent}.plans").read_text(encoding="utf-8").split("\n")
        out = []
        for line in lines:
            if not line.strip():
                continue
            _, values = line.split(":", 1)
            out.append(f"{rng.random():.6f}:{values}")
        (target / f"agent_{agent}.plans").write_text("\n".join(out) + "\n", encoding="utf-8")
    shutil.copy(source / "zero.target", target / "zero.target")
