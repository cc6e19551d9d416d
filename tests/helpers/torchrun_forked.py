"""The training script of a forked torchrun (:func:`helpers.torchrun_launch.torchrun`): ``felt`` in
a worker that torchrun forked from itself (``--run-path --start-method fork``).

It gives the worker the signal handlers a new interpreter starts with (a forked worker has
torchrun's), writes its pid to ``$FELT_TEST_RANK_PIDS/<launcher pid>.<rank>`` (a forked worker's
``/proc/PID/environ`` is the launcher's, so :func:`helpers.torchrun_launch.worker_pid` cannot find it
there) and runs ``felt`` with the arguments torchrun gave.
"""

from __future__ import annotations

import os
from pathlib import Path

from helpers.forked_felt import new_interpreter_signals  # (imported already: the fork server's)

new_interpreter_signals()
if folder := os.environ.get("FELT_TEST_RANK_PIDS"):
    Path(folder, f"{os.getppid()}.{os.environ['RANK']}").write_text(str(os.getpid()))

from feltcli.cli import main  # noqa: E402  (the handlers first: as a new interpreter has them)

main()
