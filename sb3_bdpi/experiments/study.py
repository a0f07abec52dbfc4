"""Where a tuning study stands, and its best trial as a hyperparameter file entry.

    python -m sb3_bdpi.experiments.study --storage postgresql://user@dbhost/bdpi --study-name bdpi-cartpole
    python -m sb3_bdpi.experiments.study --storage ... --study-name ... --env CartPole-v1 --yml best.yml

Reads the study that ``python -m sb3_bdpi.train -optimize --storage URL --study-name NAME``
workers share, while they run or after. It prints the trials by state and the best ones, and
the best trial's hyperparameters converted as the zoo converts them for ``--trial-id``
(``sb3_bdpi.zoo.convert_bdpi_params``), merged into the env's entry of a hyperparameter file
(default: the shipped ``bdpi.yml``): a YAML entry ready for ``--conf-file``.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import yaml
from torch import nn

from sb3_bdpi import zoo


def best_entry(trial_params: dict[str, Any], base: dict[str, Any]) -> dict[str, Any]:
    """A zoo hyperparameter entry: ``base`` with a trial's parameters converted and put in.

    ``policy_kwargs`` is written as the zoo reads it, a Python expression (``nn.ReLU`` for an
    activation); the base entry's own ``policy_kwargs`` (an expression too) are kept unless the
    trial sets them.
    """
    entry = dict(base)
    base_kwargs = entry.pop("policy_kwargs", None)
    if isinstance(base_kwargs, str):
        base_kwargs = eval(base_kwargs, {"nn": nn})  # as the zoo does; the entry is the user's own
    hyperparams = zoo.convert_bdpi_params({**trial_params, "policy_kwargs": base_kwargs})
    policy_kwargs = hyperparams.pop("policy_kwargs", None)
    entry.update(hyperparams)
    if policy_kwargs:
        entry["policy_kwargs"] = "dict(" + ", ".join(f"{k}={_expression(v)}" for k, v in policy_kwargs.items()) + ")"
    return dict(sorted(entry.items()))


def _expression(value: Any) -> str:
    if isinstance(value, type) and issubclass(value, nn.Module) and getattr(nn, value.__name__, None) is value:
        return f"nn.{value.__name__}"
    return repr(value)


def summary(study: Any, top: int = 5) -> str:
    """Trials by state, and the ``top`` best finished ones."""
    trials = study.get_trials(deepcopy=False)
    states = Counter(t.state.name.lower() for t in trials)
    lines = [
        f"study {study.study_name}: {len(trials)} trials (" + ", ".join(f"{n} {s}" for s, n in states.items()) + ")"
    ]
    finished = [t for t in trials if t.value is not None and not math.isnan(t.value)]
    for t in sorted(finished, key=lambda t: t.value, reverse=True)[:top]:
        took = f"{t.duration.total_seconds():.0f} s" if t.duration else "?"
        lines.append(f"  trial {t.number:>4}  {t.value:10.2f}  {took:>7}  {t.params}")
    running = [t for t in trials if t.state.name == "RUNNING"]
    for t in running:
        steps = max(t.intermediate_values, default=None)
        at = f", last evaluation at step {steps}: {t.intermediate_values[steps]:.2f}" if steps is not None else ""
        lines.append(f"  trial {t.number:>4}  running since {t.datetime_start:%H:%M:%S}{at}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--storage", required=True, help="the Optuna storage URL the workers use")
    parser.add_argument("--study-name", required=True)
    parser.add_argument("--env", default=None, help="write the best trial as this env's entry")
    parser.add_argument("--conf-file", default="bdpi", help="the entry's base: a YAML file or a shipped name")
    parser.add_argument("--yml", type=Path, default=None, help="write the entry to this file (default: print it)")
    args = parser.parse_args(argv)

    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.load_study(study_name=args.study_name, storage=args.storage)
    print(summary(study))
    if args.env is None:
        return
    try:
        best = study.best_trial
    except ValueError:
        sys.exit("no finished trial yet")
    path = args.conf_file if Path(args.conf_file).is_file() else zoo.shipped_conf(args.conf_file)
    entries = yaml.safe_load(Path(path).read_text()) or {}
    base = entries.get(args.env, entries.get("default", {}))
    text = yaml.safe_dump({args.env: best_entry(best.params, base)}, sort_keys=False)
    header = f"# {args.env}: trial {best.number} of study {args.study_name} (value {best.value:.2f}), on {path}\n"
    if args.yml is None:
        print(header + text, end="")
    else:
        args.yml.write_text(header + text)
        print(f"wrote trial {best.number} (value {best.value:.2f}) to {args.yml}")


if __name__ == "__main__":
    main()
