"""``epos.properties`` as the Java EPOS reads it, and the dataset it points to.

Only the keys that change the computation matter here; keys Java ignores (or that do not
apply to an in-process run: loggers, GUI, paths of outputs) are ignored. A value this
implementation does not support gets a clear ``PropertiesError`` instead of a silent guess.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swarmsense.agents.costs import TARGETLESS, CostConfigError
from swarmsense.agents.formats import DatasetError, agent_plan_files, read_plans, read_target, target_files
from swarmsense.agents.params import EposParams


class PropertiesError(ValueError):
    """An ``epos.properties`` value that is malformed or not supported, with the key named."""


def parse_properties(text: str) -> dict[str, str]:
    """Java ``.properties`` lines: ``key=value`` or ``key: value``, ``#``/``!`` comments, quotes stripped."""
    values: dict[str, str] = {}
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line[0] in "#!":
            continue
        for sep in ("=", ":"):
            if sep in line:
                key, value = line.split(sep, 1)
                break
        else:
            key, value = line, ""
        value = value.strip()
        if len(value) >= 2 and value[0] == value[-1] and value[0] in "\"'":
            value = value[1:-1].strip()
        values[key.strip()] = value
    return values


@dataclass(frozen=True)
class EposExperiment:
    """A Java EPOS experiment resolved against its dataset, ready to run."""

    params: EposParams
    dataset: Path
    plans: list[np.ndarray]
    scores: list[np.ndarray]
    target: np.ndarray | None


def _int(props: dict[str, str], key: str, default: int) -> int:
    text = props.get(key)
    if text is None or text == "":
        return default
    try:
        return int(text)
    except ValueError:
        raise PropertiesError(f"{key}: {text!r} is not an integer") from None


def load_experiment(conf: Path, workdir: Path | None = None, java_compat: bool = False) -> EposExperiment:
    """Read ``conf`` and its dataset (``datasets/<dataset>`` under ``workdir``, as Java resolves it)."""
    try:
        props = parse_properties(conf.read_text(encoding="utf-8"))
    except OSError as exc:
        raise PropertiesError(f"{conf}: cannot read ({exc.strerror})") from None
    dataset_name = props.get("dataset")
    if not dataset_name:
        raise PropertiesError("dataset: missing")
    simulations = _int(props, "numSimulations", 1)
    if simulations != 1:
        raise PropertiesError(f"numSimulations: {simulations} is not supported here, only 1")
    shuffle = _int(props, "shuffle", 0)
    if shuffle != 0:
        raise PropertiesError(f"shuffle: {shuffle} is not supported here, only 0 (identity mapping)")
    weights = props.get("weightsString", "0.0,0.0")
    try:
        alpha, beta = (float(w) for w in weights.split(","))
    except ValueError:
        raise PropertiesError(f"weightsString: {weights!r} is not 'alpha,beta'") from None
    try:
        params = EposParams(
            num_iterations=_int(props, "numIterations", 40),
            num_children=_int(props, "numChildren", 2),
            global_cost=props.get("globalCostFunction", "VAR"),
            scaling=props.get("scaling", "STD"),
            local_cost=props.get("localCostFunction", "INDEX"),
            alpha=alpha,
            beta=beta,
            java_compat=java_compat,
        )
    except CostConfigError as exc:
        raise PropertiesError(str(exc)) from None
    base = Path.cwd() if workdir is None else workdir
    dataset = base / "datasets" / dataset_name
    if not dataset.is_dir():
        raise PropertiesError(
            f"dataset: {dataset} is not a directory (Java resolves datasets/<dataset> under the working directory)"
        )
    num_agents = _int(props, "numAgents", 0) or None
    num_plans = _int(props, "numPlans", 0) or None
    plan_dim = _int(props, "planDim", 0) or None
    files = agent_plan_files(dataset, num_agents)
    if not files:
        raise PropertiesError(f"dataset: no agent_0.plans in {dataset}")
    try:
        loaded = [read_plans(f, num_plans, plan_dim) for f in files]
    except DatasetError as exc:
        raise PropertiesError(str(exc)) from None
    dims = {p.shape[1] for _, p in loaded}
    if len(dims) != 1:
        raise PropertiesError(f"planDim: the agents' plans have different dimensions {sorted(dims)}; set planDim")
    dim = dims.pop()
    target = None
    if params.global_cost.upper() not in TARGETLESS:
        targets = target_files(dataset)
        if len(targets) != 1:
            names = ", ".join(t.name for t in targets) or "none"
            raise PropertiesError(
                f"globalCostFunction: {params.global_cost} needs exactly one .target file in {dataset} (found {names})"
            )
        try:
            target = read_target(targets[0], dim)
        except DatasetError as exc:
            raise PropertiesError(str(exc)) from None
    return EposExperiment(params, dataset, [p for _, p in loaded], [s for s, _ in loaded], target)
