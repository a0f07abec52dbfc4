"""``python -m sb3_bdpi.record_video``: rl-zoo3's ``record_video`` with BDPI registered.

Every flag of ``python -m rl_zoo3.record_video`` works. The zoo's script has no function to
call (its code sits under ``if __name__ == "__main__"``), so it is run with :mod:`runpy`.
"""

from __future__ import annotations

import runpy
import sys

from sb3_bdpi import zoo


def main(argv: list[str] | None = None) -> None:
    zoo.register_for_playback()
    if argv is not None:
        sys.argv = [sys.argv[0], *argv]
    runpy.run_module("rl_zoo3.record_video", run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
