"""A sweep's page (``DIR/report/index.html`` and ``report.md``): the paper's figures per method.

For each method (and each mission, fleet size and beta, where the sweep has several): the median
of inefficiency, RSS, planned energy and, for flown cells, measured energy and mission time over
its seeds, with a 95 % interval of that median (a percentile bootstrap, 10,000 resamples, seeded:
the same table every time), drawn as points with bars and tabled beside them.
"""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any

import numpy as np

FIGURES = [
    ("inefficiency", "inefficiency (%)", 100.0),
    ("rss", "RSS", 1.0),
    ("energy_planned_j", "planned energy (kJ)", 0.001),
    ("energy_measured_j", "measured energy (kJ)", 0.001),
    ("mission_s", "mission time (s)", 1.0),
]
"""(results.csv column, label, scale) of each figure; a column no row has is left out."""
RESAMPLES = 10_000


def median_interval(values: list[float], seed: int = 0) -> tuple[float, float, float]:
    """The median and a 95 % percentile-bootstrap interval of it (a single value: no width)."""
    data = np.asarray(values, dtype=np.float64)
    if data.size < 2:
        return float(data[0]), float(data[0]), float(data[0])
    draws = np.random.default_rng(seed).choice(data, size=(RESAMPLES, data.size), replace=True)
    low, high = np.percentile(np.median(draws, axis=1), [2.5, 97.5])
    return float(np.median(data)), float(low), float(high)


def _groups(rows: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """Rows by what differs but the seed: the method, and mission, fleet size and beta where they
    vary among one method's rows (greedy's beta is 1 by itself: not a difference of the sweep)."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for method in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == method]
        varying = [k for k in ("mission", "drones", "beta") if len({r.get(k) for r in mine}) > 1]
        for row in mine:
            label = " ".join([str(method)] + [f"{k} {row.get(k)}" for k in varying])
            groups.setdefault(label, []).append(row)
    return groups


def summary(rows: list[dict[str, Any]]) -> tuple[list[str], list[list[str]], dict]:
    """The table's header and rows (median [low, high] per figure), and the numbers for the plot."""
    groups = _groups(rows)
    figures = [f for f in FIGURES if any(f[0] in r for r in rows)]
    header = ["", "runs"] + [label for _, label, _ in figures]
    table, points = [], {}
    for name, members in groups.items():
        cells = [name, str(len(members))]
        for column, _, scale in figures:
            values = [r[column] * scale for r in members if isinstance(r.get(column), int | float)]
            if not values:
                cells.append("-")
                continue
            mid, low, high = median_interval(values)
            points[name, column] = (mid, low, high)
            cells.append(f"{mid:.4g} [{low:.4g}, {high:.4g}]")
        table.append(cells)
    return header, table, {"groups": list(groups), "figures": figures, "points": points}


def write_sweep_report(out: Path, rows: list[dict[str, Any]], title: str) -> Path:
    """``out/report/``: the figure, the page and its Markdown twin; returns the page."""
    folder = out / "report"
    folder.mkdir(parents=True, exist_ok=True)
    header, table, plotted = summary(rows)
    _figure(folder / "methods.png", plotted)
    seeds = sorted({r["seed"] for r in rows})
    note = f"{len(rows)} runs; medians over seeds {', '.join(map(str, seeds))} with 95 % bootstrap intervals"
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>" for row in table)
    page = (
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        "<style>body{font-family:sans-serif;max-width:1200px;margin:1em auto}table{border-collapse:collapse}"
        "td,th{border:1px solid #ccc;padding:3px 6px;text-align:right}img{max-width:100%}</style></head><body>"
        f"<h1>{html.escape(title)}</h1><p>{html.escape(note)}; every run in "
        f"<a href='../results.csv'>results.csv</a></p><table><thead><tr>{head}</tr></thead><tbody>{body}</tbody>"
        "</table><img src='methods.png' alt='the figures per method'></body></html>\n"
    )
    (folder / "index.html").write_text(page, encoding="utf-8")
    lines = [f"# {title}", "", note, "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in table] + ["", "![the figures per method](methods.png)", ""]
    (folder / "report.md").write_text("\n".join(lines), encoding="utf-8")
    return folder / "index.html"


def _figure(path: Path, plotted: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures, groups = plotted["figures"], plotted["groups"]
    fig, axes = plt.subplots(1, len(figures), figsize=(3.6 * len(figures), 0.5 * len(groups) + 2.2), squeeze=False)
    for ax, (column, label, _) in zip(axes[0], figures, strict=True):
        for y, group in enumerate(groups):
            if (group, column) in plotted["points"]:
                mid, low, high = plotted["points"][group, column]
                ax.errorbar([mid], [y], xerr=[[mid - low], [high - mid]], fmt="o", capsize=3, color="C0")
        ax.set_yticks(range(len(groups)), groups if ax is axes[0][0] else [""] * len(groups))
        ax.set_title(label, fontsize=10)
        ax.grid(axis="x", alpha=0.3)
        ax.invert_yaxis()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
