"""Probes that each need a fresh import of feltcli, run in children forked from one launcher.

A launcher (``python -c CODE``) imports what every probe may share (the libraries, or only
feltcli's start-up path) once, then :func:`fork_each` forks a child per case: each child starts
from the launcher's imports and from nothing an earlier case imported, as a new interpreter would,
without paying an interpreter's start (torch alone is seconds of CPU) per case. The launcher puts
the tests folder on ``sys.path`` to import this module; it imports nothing of feltcli itself.
"""

from __future__ import annotations

import json
import os
import sys
import traceback
from collections.abc import Callable
from typing import Any


def fork_each(cases: list[Any], probe: Callable[[Any], Any]) -> list[Any]:
    """``probe(case)`` for each case, one after the other, each in a child forked from this process;
    what each returned (through JSON). A probe that raises fails the launcher, naming its case."""
    results = []
    for case in cases:
        sys.stdout.flush()
        sys.stderr.flush()
        read, write = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: one probe, its result down the pipe
            os.close(read)
            code = 1
            try:
                report = json.dumps(probe(case)).encode()
                sys.stdout.flush()
                sys.stderr.flush()
                os.write(write, report)
                code = 0
            except BaseException:
                traceback.print_exc()
            finally:
                sys.stderr.flush()
                os._exit(code)
        os.close(write)
        with os.fdopen(read) as report_file:
            report = report_file.read()
        status = os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])
        assert status == 0, f"the probe of {case!r} failed (exit {status})"
        results.append(json.loads(report))
    return results
