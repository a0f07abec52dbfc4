"""The sample-efficiency report: plot and table from the CSVs of benchmarks/sample_efficiency.py.

    python benchmarks/sample_efficiency_report.py     # benchmarks/results/ -> docs/_static/sample_efficiency.png,
                                                      # docs/_bench_sample_efficiency.md

Reads every ``sample_efficiency__*__eval[.partial].csv`` and its ``__episodes`` CSV in ``--out``
(a run's final CSVs before its partial ones), and ``sample_efficiency_invocations.csv`` for the
commands and machines. Computes nothing that needs the runs' models.
"""

from __future__ import annotations

import argparse
import glob
from pathlib import Path

import numpy as np
from sample_efficiency import ALGOS, BDPI_ALGOS, DEFAULT_OUT, ENVS, INVOCATIONS, ROOT, VARIANTS, hyperparams, read_csv

DEFAULT_PNG = ROOT / "docs" / "_static" / "sample_efficiency.png"
DEFAULT_MD = ROOT / "docs" / "_bench_sample_efficiency.md"
SOLVED = {"CartPole-v1": 475.0}  # evaluation return that counts as solved
EPISODE_MARK = {"LunarLander-v3": 300}  # training episode at which the mean return is read
EPISODE_TARGET = {"LunarLander-v3": 150.0}
EPISODE_AXIS = {"LunarLander-v3": 1000}  # episodes shown: PPO's 16 envs run 3,000+ short ones
EPISODE_WINDOW = 10  # training returns are averaged over this many episodes
COLORS = {
    "bdpi": "tab:red",
    "bdpi-light": "tab:orange",
    "bdpi-sequential": "tab:purple",
    "bdpi-constlr": "tab:brown",
    "dqn": "tab:blue",
    "ppo": "tab:green",
}


# --------------------------------------------------------------------------- curves
def load_runs(out: Path) -> dict:
    """{(algo, env): {seed: dict(eval=rows, episodes=rows, partial=bool)}}, finished runs preferred."""
    runs: dict = {}
    for path in sorted(glob.glob(str(out / "sample_efficiency__*__eval*.csv"))):
        partial = path.endswith(".partial.csv")
        rows = read_csv(Path(path))
        if not rows:
            continue
        key, seed = (rows[0]["algo"], rows[0]["env"]), int(rows[0]["seed"])
        if not partial or seed not in runs.get(key, {}):
            ep_path = Path(path.replace("__eval", "__episodes"))
            episodes = read_csv(ep_path) if ep_path.exists() else []
            runs.setdefault(key, {})[seed] = dict(eval=rows, episodes=episodes, partial=partial)
    return runs


def eval_curve(seed_runs: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Eval points common to every seed: (points, mean over seeds, std over seeds, n seeds)."""
    per_seed = [{int(r["eval_point"]): float(r["mean_return"]) for r in run["eval"]} for run in seed_runs.values()]
    points = sorted(set.intersection(*(set(d) for d in per_seed)))
    values = np.array([[d[p] for p in points] for d in per_seed])
    return np.array(points), values.mean(0), values.std(0), len(per_seed)


def episode_curve(seed_runs: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Training return (running mean over EPISODE_WINDOW episodes) against episode index,
    over the episodes every seed reached: (episode, mean over seeds, std over seeds)."""
    series = [np.array([float(r["return"]) for r in run["episodes"]]) for run in seed_runs.values()]
    n = min(len(s) for s in series)
    if n == 0:
        return np.array([]), np.array([]), np.array([])
    smooth = []
    for s in series:
        c = np.cumsum(np.insert(s[:n], 0, 0.0))
        idx = np.arange(1, n + 1)
        lo = np.maximum(idx - EPISODE_WINDOW, 0)
        smooth.append((c[idx] - c[lo]) / (idx - lo))
    smooth = np.array(smooth)
    return np.arange(1, n + 1), smooth.mean(0), smooth.std(0)


def make_plot(runs: dict, envs: list[str], png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(envs), figsize=(6.5 * len(envs), 8.5), squeeze=False)
    for col, env_id in enumerate(envs):
        ax_s, ax_e = axes[0, col], axes[1, col]
        for algo in ALGOS:
            seed_runs = runs.get((algo, env_id))
            if not seed_runs:
                continue
            partial = any(r["partial"] for r in seed_runs.values())
            label = f"{algo} ({len(seed_runs)} seed{'s' if len(seed_runs) > 1 else ''}{', partial' if partial else ''})"
            pts, mean, std, _ = eval_curve(seed_runs)
            ax_s.plot(pts, mean, color=COLORS[algo], label=label, marker="." if len(pts) < 40 else None)
            ax_s.fill_between(pts, mean - std, mean + std, color=COLORS[algo], alpha=0.2)
            ep, emean, estd = episode_curve(seed_runs)
            if len(ep):
                ax_e.plot(ep, emean, color=COLORS[algo], label=label)
                ax_e.fill_between(ep, emean - estd, emean + estd, color=COLORS[algo], alpha=0.2)
        ax_s.set_title(f"{env_id}: deterministic evaluation return")
        ax_s.set_xlabel("env steps")
        ax_s.set_xscale("symlog", linthresh=1000)
        right = ax_s.get_xlim()[1]
        ax_s.set_xticks([0] + [10**k for k in range(3, 7) if 10**k <= right])  # no crowding near 0
        ax_e.set_title(f"{env_id}: training return (mean of last {EPISODE_WINDOW} episodes)")
        ax_e.set_xlabel("training episodes")
        for ax in (ax_s, ax_e):
            ax.set_ylabel("return (mean ± std over seeds)")
            ax.grid(alpha=0.3)
            ax.legend(loc="best", fontsize=8)
        if env_id in SOLVED:
            for ax in (ax_s, ax_e):
                ax.axhline(SOLVED[env_id], color="k", ls=":", lw=1)
        if env_id == "LunarLander-v3":  # early crashes go far below -500: keep the learning part readable
            for ax in (ax_s, ax_e):
                ax.set_ylim(bottom=max(ax.get_ylim()[0], -600))
        if env_id in EPISODE_TARGET:
            ax_e.axhline(EPISODE_TARGET[env_id], color="k", ls=":", lw=1)
            ax_e.axvline(EPISODE_MARK[env_id], color="k", ls=":", lw=1)
        if env_id in EPISODE_AXIS:  # around the mark, not the longest curve
            ax_e.set_xlim(0, EPISODE_AXIS[env_id])
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)


def summarize(algo: str, env_id: str, seed_runs: dict) -> dict:
    finals = [float(run["eval"][-1]["mean_return"]) for run in seed_runs.values()]
    steps = [int(run["eval"][-1]["env_step"]) for run in seed_runs.values()]
    n_eps = [len(run["episodes"]) for run in seed_runs.values()]
    walls = [float(run["eval"][-1]["wall_s"]) for run in seed_runs.values()]
    budgets = sorted({int(run["eval"][0]["budget"]) for run in seed_runs.values()})
    partial = [s for s, r in seed_runs.items() if r["partial"]]
    # finished runs ended before their budget (--finish): the last env step they recorded
    last = {
        s: max(int(r["eval"][-1]["env_step"]), int(r["episodes"][-1]["env_step"]) if r["episodes"] else 0)
        for s, r in seed_runs.items()
        if not r["partial"]
    }
    ended = [step for s, step in sorted(last.items()) if step < int(seed_runs[s]["eval"][0]["budget"])]
    s = dict(
        algo=algo,
        env=env_id,
        seeds=sorted(seed_runs),
        partial=partial,
        ended=ended,
        budgets=budgets,
        steps=steps,
        final=(np.mean(finals), np.std(finals)),
        episodes=np.mean(n_eps),
        wall=np.mean(walls),
        solved=None,
        solved_seeds=None,
        mark=None,
    )
    if env_id in SOLVED:
        pts, mean, _, _ = eval_curve(seed_runs)
        hit = np.nonzero((mean >= SOLVED[env_id]) & (pts > 0))[0]  # not the untrained policy at step 0
        s["solved"] = int(pts[hit[0]]) if len(hit) else None
        per_seed = []
        for run in seed_runs.values():
            first = [
                int(r["eval_point"])
                for r in run["eval"]
                if float(r["mean_return"]) >= SOLVED[env_id] and int(r["eval_point"]) > 0
            ]
            per_seed.append(first[0] if first else None)
        s["solved_seeds"] = per_seed
    if env_id in EPISODE_MARK:
        mark = EPISODE_MARK[env_id]
        vals = []
        for run in seed_runs.values():
            rets = [float(r["return"]) for r in run["episodes"]]
            if len(rets) >= mark:
                vals.append(np.mean(rets[mark - EPISODE_WINDOW : mark]))
        s["mark"] = (np.mean(vals), np.std(vals), len(vals)) if vals else None
    return s


def fmt_solved(s: dict) -> str:
    if s["solved_seeds"] is None:
        return "–"
    first = f"{s['solved']:,}" if s["solved"] is not None else f"not within {max(s['steps']):,}"
    seeds = ", ".join(f"{v:,}" if v is not None else "never" for v in s["solved_seeds"])
    return f"{first} (per seed: {seeds})"


def fmt_mark(s: dict, env_id: str) -> str:
    if env_id not in EPISODE_MARK:
        return "–"
    if s["mark"] is None:
        return f"not reached ({s['episodes']:.0f} episodes on average)"
    mean, std, n = s["mark"]
    return f"{mean:.1f} ± {std:.1f} ({n} seed{'s' if n > 1 else ''})"


def settings_text(algo: str, env_id: str) -> str:
    try:
        params = hyperparams(algo, env_id)
    except KeyError:
        return "?"
    params.pop("policy", None)
    params["n_timesteps"] = f"{float(params.get('n_timesteps', 0)):.0f} (yml; the run's budget is in the table)"
    return ", ".join(f"{k}={v}" for k, v in params.items())


def fmt_list(values: list) -> str:
    return "[" + ", ".join(f"{v:,}" if v is not None else "never" for v in values) + "]"


def targets(summaries: dict, runs: dict) -> list[str]:
    """The targets' verdicts, one item per BDPI algo and env."""
    lines = []
    for env_id, shipped, target in (
        ("CartPole-v1", "shipped defaults", cartpole_target),
        ("LunarLander-v3", "shipped ECML settings", lunarlander_target),
    ):
        for algo in BDPI_ALGOS:
            s = summaries.get((algo, env_id))
            if s is None and algo in VARIANTS:
                continue
            name = f"`{algo}` ({shipped if algo == 'bdpi' else VARIANTS[algo]})"
            lines += target(algo, name, s, summaries, runs)
    return lines


def cartpole_target(algo: str, name: str, s: dict | None, summaries: dict, runs: dict) -> list[str]:
    """Solved in fewer env steps than the zoo's DQN, read seed by seed and on the mean curve."""
    dqn = summaries.get(("dqn", "CartPole-v1"))
    head = f"- CartPole-v1, {name} solved (eval return ≥ 475) in fewer env steps than the zoo's DQN"
    if s is None or dqn is None:
        return [head + ": **not measured**."]
    lines = []
    # (a) per seed: the first evaluation point of each seed with a mean return >= 475
    mine = [v for v in s["solved_seeds"] if v is not None]
    theirs = [v for v in dqn["solved_seeds"] if v is not None]
    seeds_txt = (
        f"{algo} seeds first at {fmt_list(s['solved_seeds'])}, DQN seeds at {fmt_list(dqn['solved_seeds'])} env steps"
    )
    if len(mine) < len(s["solved_seeds"]):
        verdict = "**not met**" if mine else "**not met** (no seed solved)"
    elif not theirs or max(mine) < min(theirs):
        verdict = "**met**, every seed before any DQN seed"
    elif np.median(mine) < np.median(theirs) and len(theirs) == len(dqn["solved_seeds"]):
        verdict = "**met** on the median seed"
    else:
        verdict = "**not met**"
    lines.append(head + f", (a) seed by seed: {verdict}: {seeds_txt} ({len(s['seeds'])} vs {len(dqn['seeds'])} seeds).")
    # (b) on the mean curve: the first evaluation point where the mean over seeds is >= 475
    if s["solved"] is None:
        pts, mean, _, _ = eval_curve(runs[(algo, "CartPole-v1")])
        verdict = (
            f"**not met** within the {max(s['steps']):,}-step budget: the mean over seeds peaks at "
            f"{mean.max():.1f} (at {int(pts[mean.argmax()]):,} steps) and ends at {s['final'][0]:.1f}, "
            "because a solved seed does not stay at 500 in every evaluation"
        )
    elif dqn["solved"] is None or s["solved"] < dqn["solved"]:
        dqn_txt = f"{dqn['solved']:,}" if dqn["solved"] is not None else f"not within {max(dqn['steps']):,}"
        verdict = f"**met**: {algo} at {s['solved']:,} env steps, DQN at {dqn_txt}"
    else:
        verdict = f"**not met**: {algo} at {s['solved']:,} env steps, DQN at {dqn['solved']:,}"
    dqn_txt = f"{dqn['solved']:,}" if dqn["solved"] is not None else "never"
    lines.append(f"  (b) on the mean over seeds: {verdict} (DQN's mean curve first ≥ 475 at {dqn_txt}).")
    return lines


def lunarlander_target(algo: str, name: str, s: dict | None, summaries: dict, runs: dict) -> list[str]:
    """Mean training return >= +150 by 300 episodes, read at episode 300 and on the mean curve."""
    head = f"- LunarLander-v3, {name} mean training return ≥ +150 by 300 episodes"
    if s is None:
        return [head + ": **not measured**."]
    lines = []
    mark, goal, n_seeds = EPISODE_MARK["LunarLander-v3"], EPISODE_TARGET["LunarLander-v3"], len(s["seeds"])
    wanted = max(3, n_seeds)  # the target asks for at least 3 seeds
    # (a) at episode 300: the mean of episodes 291-300, over the seeds that got there
    if s["mark"] is None:
        reading = (
            f"**not measured** (partial: {s['episodes']:.0f} episodes on average within "
            f"{max(s['steps']):,} env steps, {n_seeds} seed(s); last eval {s['final'][0]:.1f})"
        )
    else:
        mean, _, n = s["mark"]
        reading = "**met**" if mean >= goal else "**not met**"
        if n < wanted:
            reading += f" so far, provisional ({n} of {wanted} seeds reached episode {mark})"
        reading += f": {mean:.1f} ({n} seed(s))"
    lines.append(head + f", (a) at episode {mark} (episodes {mark - EPISODE_WINDOW + 1}–{mark}): {reading}.")
    # (b) on the mean curve: the first episode <= 300 where the mean over seeds of the
    # running mean of EPISODE_WINDOW training returns reaches the goal
    eps, mean, _ = episode_curve(runs[(algo, "LunarLander-v3")])
    hit = np.nonzero((mean >= goal) & (eps >= EPISODE_WINDOW) & (eps <= mark))[0]
    common = int(eps[-1]) if len(eps) else 0
    if len(hit):
        reading = f"**met**: first at episode {int(eps[hit[0]])}"
    elif common >= mark:
        reading = f"**not met**: the curve peaks at {mean[:mark].max():.1f} within {mark} episodes"
    else:
        peak = f", peak {mean.max():.1f}" if len(mean) else ""
        if s["partial"]:
            reading = f"**not measured** (not yet within the {common} episodes every seed reached{peak})"
        else:  # the budgets ended first
            reading = f"**not reached** within the budgets ({common} episodes every seed reached{peak})"
    if n_seeds < wanted:
        reading += f", provisional ({n_seeds} of {wanted} seeds)"
    lines.append(
        f"  (b) on the mean curve (running mean of {EPISODE_WINDOW} episodes, mean over seeds, "
        f"the episodes every seed reached): {reading}."
    )
    return lines


def write_report(
    out: Path = DEFAULT_OUT, png: Path = DEFAULT_PNG, md: Path = DEFAULT_MD, eval_episodes: int = 5
) -> None:
    runs = load_runs(out)
    log = out / INVOCATIONS
    invocations = read_csv(log) if log.exists() else []
    envs = [e for e in ENVS if any(k[1] == e for k in runs)] + sorted({k[1] for k in runs} - set(ENVS))
    make_plot(runs, envs, png)
    summaries = {k: summarize(*k, v) for k, v in runs.items()}
    total_run_s = sum(float(r["eval"][-1]["wall_s"]) for v in runs.values() for r in v.values())
    machines = sorted({r["machine"] for r in invocations if r.get("machine")})
    lines = [
        "<!-- Made by benchmarks/sample_efficiency_report.py; included by docs/benchmarks.md (under its "
        "'Sample efficiency' heading). Do not edit by hand. -->",
        "",
        "![sample efficiency](_static/sample_efficiency.png)",
        "",
        "Top: deterministic evaluation return (separate env, "
        f"{eval_episodes} episodes per point) against env steps. Bottom: training return (Monitor, mean of "
        f"the last {EPISODE_WINDOW} episodes) against training episodes, over the episodes every seed reached. "
        "Lines are the mean over seeds, bands ± one standard deviation over seeds. The env-step axis is linear up "
        "to 1,000 and logarithmic above; LunarLander's return axis is cut at −600 (early crashes go lower) and "
        f"its episode axis at {EPISODE_AXIS['LunarLander-v3']:,} (PPO's curve goes on beyond).",
        "",
        "### Targets",
        "",
        *targets(summaries, runs),
        "",
        "### Table",
        "",
        "| algo | env | seeds | budget (env steps) | training episodes (mean) | final eval return | "
        "first env step with mean eval ≥ 475 | mean training return at episode 300 (eps 291–300) | wall per run (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for env_id in envs:
        for algo in ALGOS:
            s = summaries.get((algo, env_id))
            if s is None:
                continue
            seeds = ", ".join(str(x) for x in s["seeds"])
            if s["partial"]:
                seeds += f" (partial: {', '.join(str(x) for x in s['partial'])}, stopped at {min(s['steps']):,})"
            budget = "/".join(f"{b:,}" for b in s["budgets"])
            if s["ended"]:
                budget += f" (ended at {', '.join(f'{x:,}' for x in s['ended'])})"
            lines.append(
                f"| {algo} | {env_id} | {seeds} | {budget} | {s['episodes']:.0f} | "
                f"{s['final'][0]:.1f} ± {s['final'][1]:.1f} | {fmt_solved(s)} | {fmt_mark(s, env_id)} | "
                f"{s['wall']:.0f} |"
            )
    lines += [
        "",
        "Final eval return: the last evaluation point of each seed (mean over its episodes), then mean ± std "
        "over seeds. First env step: the first evaluation point at which the mean over seeds reaches 475 (its "
        "resolution is the evaluation interval; the untrained policy at step 0 does not count, a deterministic "
        "random network sometimes balances CartPole); per seed in brackets. Ended at: a run ended before its "
        "budget at its checkpoint (`--finish`), once it had what it was run for. Wall per run includes the "
        "evaluations.",
        "",
        "### Settings",
        "",
        "- `dqn`, `ppo`: rl-zoo3's tuned entries (installed `rl_zoo3/hyperparams/{dqn,ppo}.yml`), schedules "
        "converted with rl-zoo3's `ExperimentManager._preprocess_schedules`; a `lin_` schedule runs linearly over "
        "the budget of the run (so over the capped budget where the budget is below the zoo's n_timesteps).",
        "- `bdpi`: this project's `hyperparams/bdpi.yml` as shipped.",
        *(f"- `{name}`: the `bdpi` entry with {changes}." for name, changes in VARIANTS.items()),
        "",
    ]
    for env_id in envs:
        for algo in ALGOS:
            if (algo, env_id) in summaries:
                lines.append(f"- `{algo}` on {env_id}: {settings_text(algo, env_id)}")
    lines += [
        "",
        "### How it was run",
        "",
        f"- Commands (`benchmarks/results/{INVOCATIONS}`; a later call skips the runs an earlier one finished):",
        *[
            f"  - `{r['command']}` ({r['started']}, {r['runs']} runs, "
            + (f"wall time {float(r['wall_s']) / 60:.1f} min)" if r["wall_s"] else "stopped before the end)")
            for r in invocations
        ],
        f"- Machine: {'; '.join(machines) or '?'}; no GPU; 1 torch thread per run unless the command says "
        f"--threads, {', '.join(sorted({r['jobs'] for r in invocations}))} runs at once.",
        f"- Wall time of the invocations that ran to the end: "
        f"{sum(float(r['wall_s']) for r in invocations if r['wall_s']) / 60:.1f} min.",
        f"- Sum of the per-run wall times over all runs in the table: {total_run_s / 60:.1f} min.",
        "- Raw data: `benchmarks/results/sample_efficiency__*__eval.csv` (one row per evaluation point) and "
        "`...__episodes.csv` (one row per training episode); `...partial.csv` marks a run that was stopped before "
        "its end and can be continued from its checkpoint (`benchmarks/results/checkpoints/`).",
    ]
    md.parent.mkdir(parents=True, exist_ok=True)
    md.write_text("\n".join(lines) + "\n")
    print(f"wrote {png} and {md}")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="folder of the CSVs")
    p.add_argument("--png", type=Path, default=DEFAULT_PNG)
    p.add_argument("--md", type=Path, default=DEFAULT_MD)
    p.add_argument("--eval-episodes", type=int, default=5, help="evaluation episodes per point, for the caption")
    args = p.parse_args(argv)
    write_report(args.out, args.png, args.md, args.eval_episodes)


if __name__ == "__main__":
    main()
