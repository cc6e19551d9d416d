"""tests/helpers/forked_felt.py gives a forked command what a new `felt` process has: its own pid,
exit code, streams, environment, folder, session and a new interpreter's signal handlers (the signal
and kill -9 tests rely on each)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
from pathlib import Path

from feltcli import __version__
from helpers import forked_felt

PROBE = """
import json, os, signal, sys
handlers = {name: repr(signal.getsignal(getattr(signal, name))) for name in ("SIGINT", "SIGTERM", "SIGUSR1")}
print(json.dumps({"argv": sys.argv, "cwd": os.getcwd(), "env": os.environ.get("FELT_PROBE"),
                  "pid": os.getpid(), "pgid": os.getpgid(0), "handlers": handlers}))
sys.stderr.write("to stderr\\n")
sys.exit(int(sys.argv[1]))
"""


def test_felt_runs_with_its_exit_code_and_output() -> None:
    done = forked_felt.run(["felt", "--version"], timeout=120)
    assert (done.returncode, done.stdout) == (0, f"felt {__version__}\n")
    refused = forked_felt.run(["felt", "sync", "/nonexistent-raw", "/tmp/never.zarr"], timeout=120)
    assert refused.returncode == 2 and refused.stderr.startswith("error: /nonexistent-raw: ")


def test_a_script_gets_its_argv_folder_environment_session_and_fresh_handlers(tmp_path: Path) -> None:
    script = tmp_path / "probe.py"
    script.write_text(PROBE)
    env = {**os.environ, "FELT_PROBE": "yes"}
    process = forked_felt.start([str(script), "7"], env=env, cwd=tmp_path, text=True, start_new_session=True)
    out, err = process.communicate(timeout=120)
    seen = json.loads(out)
    assert process.returncode == 7 and err == "to stderr\n"
    assert seen["argv"] == [str(script), "7"] and seen["cwd"] == str(tmp_path) and seen["env"] == "yes"
    assert seen["pid"] == process.pid and seen["pgid"] == process.pid  # a session of its own
    assert seen["handlers"]["SIGINT"] == repr(signal.default_int_handler)
    assert seen["handlers"]["SIGTERM"] == seen["handlers"]["SIGUSR1"] == repr(signal.SIG_DFL)


def test_a_signal_from_outside_ends_it_as_popen_reports_it(tmp_path: Path) -> None:
    script = tmp_path / "wait.py"
    script.write_text("import time\ntime.sleep(120)\n")
    process = forked_felt.start([str(script)], stdout=subprocess.DEVNULL)
    assert process.poll() is None
    process.send_signal(signal.SIGTERM)
    out, err = process.communicate(timeout=60)
    assert process.returncode == -signal.SIGTERM and out is None and err == b""
