"""torchrun whose workers are forked from the launcher once it imported the command's modules.

``python torchrun_forked.py --launcher MODULES TORCHRUN_ARGS...`` imports ``MODULES`` (commas) and
runs torchrun's own ``main`` (:mod:`torch.distributed.run`) with ``TORCHRUN_ARGS``, which name this
file as the training script under ``--run-path --start-method fork``: torchrun's agent, rendezvous,
environment and failure handling as a user's ``torchrun`` has them, but each worker is a fork of the
launcher instead of a new interpreter that imports torch (2 s of CPU a worker; 4 s for ``felt train``,
whose AdamW imports ``torch._dynamo``).

Run as the training script (in a forked worker), this file gives the worker the signal handlers a
new interpreter starts with (the launcher's are torchrun's), writes its pid to
``$FELT_TEST_RANK_PIDS/<launcher pid>.<rank>`` (a forked worker's ``/proc/PID/environ`` is the
launcher's, so :func:`helpers.torchrun_launch.worker_pid` cannot find it there) and runs ``felt``.
"""

from __future__ import annotations

import importlib
import os
import signal
import sys
from pathlib import Path


def _launch(modules: str, torchrun_args: list[str]) -> None:
    for name in filter(None, modules.split(",")):
        importlib.import_module(name)
    from torch.distributed.run import main

    sys.argv = ["torchrun", *torchrun_args]
    main()


def _worker() -> None:
    for signum in (signal.SIGTERM, signal.SIGUSR1, signal.SIGHUP):
        signal.signal(signum, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    folder = os.environ.get("FELT_TEST_RANK_PIDS")
    if folder:
        Path(folder, f"{os.getppid()}.{os.environ['RANK']}").write_text(str(os.getpid()))
    from feltcli.cli import main

    main()


if __name__ == "__main__":
    if sys.argv[1:2] == ["--launcher"]:
        _launch(sys.argv[2], sys.argv[3:])
    else:
        _worker()
