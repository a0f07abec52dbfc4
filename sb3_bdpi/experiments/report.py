"""Curves, figure and table of the paper experiment, from the zoo's run folders."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np

# Two-sided 95% Student t quantiles, by degrees of freedom (n_seeds - 1)
T95 = {1: 12.71, 2: 4.30, 3: 3.18, 4: 2.78, 5: 2.57, 6: 2.45, 7: 2.36, 8: 2.31, 9: 2.26, 10: 2.23}
# The paper's claim, best first
PAPER_RANKING = ("camera_acting", "camera_both", "camera_learning", "camera")


def training_returns(run: Any) -> np.ndarray:
    """Per training episode: (env step at its end, return), from the zoo's Monitor file."""
    path = run.log_dir / "0.monitor.csv"
    rows = list(csv.DictReader(line for line in path.read_text().splitlines() if not line.startswith("#")))
    lengths = np.array([float(r["l"]) for r in rows])
    return np.stack([np.cumsum(lengths), [float(r["r"]) for r in rows]], axis=1) if rows else np.zeros((0, 2))


def deployment_returns(run: Any) -> np.ndarray:
    """Per evaluation: (env step, mean return of the policy alone), from evaluations.npz."""
    path = run.log_dir / "evaluations.npz"
    if not path.is_file():
        return np.zeros((0, 2))
    data = np.load(path)
    return np.stack([data["timesteps"], data["results"].mean(axis=1)], axis=1)


def mean_ci(values: list[float]) -> tuple[float, float]:
    """Mean and half-width of its 95% interval (nan with a single value)."""
    a = np.asarray(values, dtype=float)
    if len(a) < 2:
        return float(a.mean()) if len(a) else float("nan"), float("nan")
    return float(a.mean()), T95.get(len(a) - 1, 1.96) * float(a.std(ddof=1)) / np.sqrt(len(a))


def summarise(runs: list[Any]) -> dict[str, dict[str, Any]]:
    summary: dict[str, dict[str, Any]] = {}
    for run in runs:
        train, deploy = training_returns(run), deployment_returns(run)
        s = summary.setdefault(run.setting.name, {"label": run.label, "final": [], "auc": [], "deploy": [], "best": []})
        if len(train):
            tail = train[-max(1, len(train) // 10) :, 1]  # last 10% of the episodes
            s["final"].append(float(tail.mean()))
            s["auc"].append(float(train[:, 1].mean()))  # area under the curve per episode
        if len(deploy):
            s["deploy"].append(float(deploy[-1, 1]))
            s["best"].append(float(deploy[:, 1].max()))
    return summary


def write_csv(runs: list[Any], path: Path) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["setting", "seed", "curve", "episode", "env_step", "return"])
        for run in runs:
            for i, (step, ret) in enumerate(training_returns(run)):
                writer.writerow([run.setting.name, run.seed, "training", i + 1, int(step), ret])
            for step, ret in deployment_returns(run):
                writer.writerow([run.setting.name, run.seed, "deployment", "", int(step), ret])


def plot(runs: list[Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_deploy, ax_train) = plt.subplots(1, 2, figsize=(12, 4.5))  # deployment first: the result
    by_setting: dict[str, list[Any]] = {}
    for run in runs:
        by_setting.setdefault(run.setting.name, []).append(run)
    for index, group in enumerate(by_setting.values()):
        label, color = group[0].label, f"C{index}"  # one colour per setting in both panels
        curves = [training_returns(r)[:, 1] for r in group]
        n = min((len(c) for c in curves), default=0)
        if n:
            w = max(1, min(10, n // 3))  # moving average over w episodes
            stack = np.stack([np.convolve(c[:n], np.ones(w) / w, mode="valid") for c in curves])
            x = np.arange(stack.shape[1]) + w
            ax_train.plot(x, stack.mean(0), label=label, color=color, marker="o" if len(x) < 20 else None)
            ax_train.fill_between(x, stack.min(0), stack.max(0), alpha=0.2, color=color)
        if group[0].setting.env.startswith("EpuckCamera"):
            evals = [deployment_returns(r) for r in group]
            m = min((len(e) for e in evals), default=0)
            if m:
                values = np.stack([e[:m, 1] for e in evals])
                ax_deploy.plot(evals[0][:m, 0], values.mean(0), marker="o", label=label, color=color)
                ax_deploy.fill_between(evals[0][:m, 0], values.min(0), values.max(0), alpha=0.2, color=color)
    ax_train.set(title="Training return per episode (mean, min-max over seeds)", xlabel="episode", ylabel="return")
    ax_deploy.set(title="Deployment: camera policy alone, no advisor", xlabel="env steps", ylabel="mean return")
    for ax in (ax_train, ax_deploy):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def deployment_statement(summary: dict[str, dict[str, Any]]) -> str:
    """One plain sentence: does transfer give a better camera-only robot in this run?"""
    alone = summary.get("camera", {}).get("deploy", [])
    advised = {k: summary[k]["deploy"] for k in PAPER_RANKING[:-1] if summary.get(k, {}).get("deploy")}
    if not alone or not advised:
        return "Whether transfer gives a better camera-only robot cannot be said: a camera setting has no evaluation."
    best = max(advised, key=lambda k: np.mean(advised[k]))
    (best_mean, best_half), (alone_mean, alone_half) = mean_ci(advised[best]), mean_ci(alone)
    if np.isnan(best_half) or np.isnan(alone_half):
        verdict = "one seed cannot tell whether that is more than chance"
    elif best_mean - best_half > alone_mean + alone_half:
        verdict = "transfer gives a better camera-only robot (the 95% intervals do not overlap)"
    elif best_mean > alone_mean:
        verdict = "transfer may give a better camera-only robot, but the 95% intervals overlap"
    else:
        verdict = "transfer does not give a better camera-only robot in this run"
    return (
        f"Deployed alone, the camera policy learned without transfer scores {alone_mean:.1f} and the best "
        f"transferred one ({summary[best]['label']}) {best_mean:.1f}: {verdict}."
    )


def ranking_statement(summary: dict[str, dict[str, Any]]) -> str:
    finals = {k: np.mean(summary[k]["final"]) for k in PAPER_RANKING if summary.get(k, {}).get("final")}
    if len(finals) < len(PAPER_RANKING):
        return "The paper's ranking cannot be checked: some camera settings have no finished episode."
    observed = sorted(finals, key=finals.get, reverse=True)
    holds = tuple(observed) == PAPER_RANKING
    order = " > ".join(f"{k} ({finals[k]:.1f})" for k in observed)
    verdict = "holds" if holds else "does not hold"
    return (
        f"Observed order of the final training return: {order}. The paper's ranking "
        f"(acting > both > learning > no transfer) {verdict} in this run."
    )


def write(runs: list[Any], out: Path, results_md: Path, command: str, machine: str, wall: float | None) -> None:
    """Curves, figure and report; ``wall``: this invocation's seconds, None if it ran no run."""
    out.mkdir(parents=True, exist_ok=True)
    write_csv(runs, out / "curves.csv")
    figure = out / "paper.png"
    plot(runs, figure)
    # The report shows a copy of the figure next to it, so that it renders wherever it is written
    results_md.parent.mkdir(parents=True, exist_ok=True)
    shown = figure if results_md.parent.resolve() == out.resolve() else results_md.with_name(f"{results_md.stem}.png")
    if shown != figure:
        shutil.copyfile(figure, shown)
    summary = summarise(runs)
    run_walls = sum(json.loads((r.folder / "finished.json").read_text())["wall_s"] for r in runs)
    seeds = len({r.seed for r in runs})

    def cell(values: list[float]) -> str:
        mean, half = mean_ci(values)
        return "n/a" if np.isnan(mean) else (f"{mean:.1f}" if np.isnan(half) else f"{mean:.1f} ± {half:.1f}")

    def table(*columns: str) -> list[str]:
        """A row per setting; ``columns``: (heading, summary key) pairs, flattened."""
        headings, keys = columns[::2], columns[1::2]
        rows = [f"| {s['label']} | " + " | ".join(cell(s[k]) for k in keys) + " |" for s in summary.values()]
        return ["| setting | " + " | ".join(headings) + " |", "|---|" + "---:|" * len(keys), *rows]

    lines = [
        "# Results: the paper's experiment",
        "",
        f"![training and deployment returns]({shown.name})",
        "",
        f"Command: `{command}`  ",
        f"Machine: {machine}. Wall time: "
        + (f"{wall:.0f} s for this invocation" if wall is not None else "no run left for this invocation")
        + f", {run_walls:.0f} s summed over the {len(runs)} runs ({seeds} seed(s) per setting).",
        "",
        "## Deployment: the policy alone",
        "",
        deployment_statement(summary),
        "",
        *table("deployment return (policy alone, last evaluation)", "deploy", "best evaluation", "best"),
        "",
        "Mean ± half-width of the 95% t-interval over seeds (n/a with one seed). Deployment return: the "
        "zoo's evaluation of the learned policy alone (`model.predict`, deterministic, no advisor) from "
        "random start poses; best evaluation: the best of a run's evaluations (its `best_model.zip`).",
        "",
        "## Training: what the robot did while it learned",
        "",
        *table("final training return", "final", "area under the curve (mean return per episode)", "auc"),
        "",
        "Final training return: mean over the last 10% of each run's training episodes, as the advised "
        "(acting-time) behaviour is what the robot did while learning.",
        "",
        ranking_statement(summary),
        "",
    ]
    results_md.write_text("\n".join(lines))
    print(f"wrote {out / 'curves.csv'}, {figure} and {results_md}")
