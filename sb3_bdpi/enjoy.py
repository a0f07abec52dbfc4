"""``python -m sb3_bdpi.enjoy``: rl-zoo3's ``enjoy`` with BDPI registered.

Every flag of ``python -m rl_zoo3.enjoy`` works; BDPI models are loaded without their
replay buffer, as the zoo does for its own off-policy algorithms.
"""

from __future__ import annotations

import sys

from sb3_bdpi import zoo


def main(argv: list[str] | None = None) -> None:
    zoo.register_for_playback()
    from rl_zoo3.enjoy import enjoy

    args = sys.argv[1:] if argv is None else argv
    sys.argv = [sys.argv[0], *zoo.with_env_packages(args)]  # the zoo parses sys.argv itself
    enjoy()


if __name__ == "__main__":
    main()
