"""Mean and 95% interval over seeds of ``deployed_actions.py --csv`` rows.

Usage: python benchmarks/deployment_table.py benchmarks/results/camera_deployment.csv

Rows whose model label ends in `` seed <k>`` are grouped by what comes before it; the others
(the baselines) are printed as they are. Interval: mean ± half-width of the 95% Student-t
interval over the group's seeds.
"""

from __future__ import annotations

import argparse
import csv
import re
from pathlib import Path

import numpy as np
from scipy import stats

COLUMNS = ("return", "turns or brakes", "agrees", "critics agree")


def interval(values: list[float]) -> str:
    x = np.asarray(values, dtype=float)
    if len(x) < 2:
        return f"{x.mean():.2f}"
    half = stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x))
    return f"{x.mean():.2f} ± {half:.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("csv", type=Path)
    args = parser.parse_args()
    groups: dict[str, list[dict]] = {}
    baselines = []
    for row in csv.DictReader(args.csv.open()):
        match = re.fullmatch(r"(.*) seed \d+", row["model"])
        if match:
            groups.setdefault(match.group(1), []).append(row)
        else:
            baselines.append(row)
    print("| policy, deployed alone | seeds | " + " | ".join(COLUMNS) + " |")
    print("|---|---:|" + "---:|" * len(COLUMNS))
    for name, rows in groups.items():
        cells = [interval([float(r[c]) for r in rows]) for c in COLUMNS]
        print(f"| {name} | {len(rows)} | " + " | ".join(cells) + " |")
    for row in baselines:
        cells = [f"{float(row[c]):.2f}" if row.get(c) else "–" for c in COLUMNS]
        print(f"| {row['model']} | – | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
