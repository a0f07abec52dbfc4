"""Run one grid job's command and take it down with its parent: ``python -m sb3_bdpi.experiments.supervise
PARENT_PID COMMAND...``.

:func:`sb3_bdpi.experiments.grid.execute` starts this in a session (process group) of its own,
which the command and anything it starts belong to. Stopping the job is one ``killpg``; and
if the process that started it dies without stopping it (a Dask worker killed with SIGKILL),
this notices that its parent is gone and kills the group, so no training outlives its grid.
Unlike ``PR_SET_PDEATHSIG`` from a ``preexec_fn``, nothing runs between fork and exec in a
threaded parent, and nothing depends on which of the parent's threads forked.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys

PARENT_POLL_S = 0.2


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print("usage: python -m sb3_bdpi.experiments.supervise PARENT_PID COMMAND...", file=sys.stderr)
        return 2
    parent, command = int(argv[0]), argv[1:]
    if os.getppid() != parent:  # the parent died before this started
        return 1
    child = subprocess.Popen(command)  # in this process group, which the job's stop kills as a whole
    while True:
        try:
            return child.wait(timeout=PARENT_POLL_S)
        except subprocess.TimeoutExpired:
            if os.getppid() != parent:  # orphaned: re-parented to init or a subreaper
                os.killpg(0, signal.SIGKILL)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
