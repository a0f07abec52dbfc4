"""``python -m sb3_bdpi.train``: rl-zoo3's ``train`` with BDPI registered.

Every flag of ``python -m rl_zoo3.train`` works. ``--algo`` defaults to ``bdpi``, and with
``--algo bdpi`` the shipped ``hyperparams/bdpi.yml`` is used unless ``--conf-file`` is given
(a path, or the bare name of a shipped file such as ``bdpi_camera_acting``). The evaluation
callback also reports the advised policy (``eval/advised_mean_reward``) for models with an
advisor.
"""

from __future__ import annotations

import sys

from sb3_bdpi import zoo


def main(argv: list[str] | None = None) -> None:
    zoo.register()
    zoo.use_advised_eval()
    from rl_zoo3.train import train

    args = sys.argv[1:] if argv is None else argv
    # The zoo parses sys.argv itself
    try:
        zoo_args = zoo.with_default_conf(args)
    except FileNotFoundError as error:
        sys.exit(f"sb3_bdpi.train: error: {error}")
    sys.argv = [sys.argv[0], *zoo_args]
    train()


if __name__ == "__main__":
    main()
