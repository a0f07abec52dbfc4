"""Mean and 95% interval over seeds of ``deployed_actions.py --csv`` rows.

Usage: python benchmarks/deployment_table.py benchmarks/results/camera_deployment.csv
       python benchmarks/deployment_table.py benchmarks/results/camera_fs4_deployment.csv \
           benchmarks/results/imitation_baselines.csv --poses fixed

Rows whose model label ends in `` seed <k>`` are grouped by what comes before it; the others
(the baselines) are printed as they are, once per label over all the files. ``--poses PREFIX``
keeps only the rows whose ``poses`` column (where a file has one) starts with PREFIX.
Interval: mean ± half-width of the 95% Student-t interval over the group's seeds.
"""

from __future__ import annotations

import argparse
import csv
import re
from pathlib import Path

import numpy as np
from scipy import stats

COLUMNS = ("return", "turns or brakes", "agrees", "critics agree", "critics forward", "critics forward near walls")


def interval(values: list[float], digits: int = 2) -> str:
    x = np.asarray(values, dtype=float)
    if len(x) < 2:
        return f"{x.mean():.{digits}f}"
    half = stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x))
    return f"{x.mean():.{digits}f} ± {half:.{digits}f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("csv", type=Path, nargs="+")
    parser.add_argument("--poses", default="", help="only rows whose 'poses' column starts with this")
    args = parser.parse_args()
    groups: dict[str, list[dict]] = {}
    baselines: dict[str, dict] = {}
    for path in args.csv:
        for row in csv.DictReader(path.open()):
            if not row.get("poses", args.poses).startswith(args.poses):
                continue
            match = re.fullmatch(r"(.*) seed \d+", row["model"])
            if match:
                groups.setdefault(match.group(1), []).append(row)
            else:
                baselines.setdefault(row["model"], row)
    baselines = list(baselines.values())
    print("| policy, deployed alone | seeds | " + " | ".join(COLUMNS) + " | poses below 0 | per seed |")
    print("|---|---:|" + "---:|" * len(COLUMNS) + "---:|---|")
    for name, rows in groups.items():
        # a column older files lack (critics forward, near walls), or a baseline's "–": over the rows that have it
        cells = [interval(measured) if (measured := [float(r[c]) for r in rows if r.get(c)]) else "–" for c in COLUMNS]
        below, poses = below_zero(rows)
        per_seed = ", ".join(f"{float(r['return']):.1f}" for r in rows)
        print(f"| {name} | {len(rows)} | " + " | ".join(cells) + f" | {below} of {poses} | {per_seed} |")
    for row in baselines:
        cells = [f"{float(row[c]):.2f}" if row.get(c) else "–" for c in COLUMNS]
        below, poses = below_zero([row])
        print(f"| {row['model']} | – | " + " | ".join(cells) + f" | {below} of {poses} | |")
    if groups:
        print("\nPer pose (mean ± 95% interval over seeds; baselines as measured):\n")
        n_poses = max(len(r.get("per pose", "").split()) for rows in groups.values() for r in rows)
        print("| policy | " + " | ".join(f"pose {k}" for k in range(n_poses)) + " |")
        print("|---|" + "---:|" * n_poses)
        for name, rows in [*groups.items(), *((r["model"], [r]) for r in baselines)]:
            returns = np.array([[float(x) for x in r["per pose"].split()] for r in rows if r.get("per pose")])
            if returns.size:
                print(f"| {name} | " + " | ".join(interval(list(column), digits=0) for column in returns.T) + " |")


def below_zero(rows: list[dict]) -> tuple[int, int]:
    """Poses (over all rows) whose return is below 0: the robot ended at a wall."""
    returns = [float(x) for r in rows for x in (r.get("per pose") or "").split()]
    return sum(x < 0 for x in returns), len(returns)


if __name__ == "__main__":
    main()
