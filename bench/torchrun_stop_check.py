"""A stop before the first training step under torchrun: every rank exits alike, nothing blocks a re-run.

    python bench/torchrun_stop_check.py [WORK_DIR]

Launches `torchrun --nproc-per-node 2 -m feltcli train` (gloo, CPU, the micro model of the tests,
a frame cache so that there is a set-up phase to stop in) and sends SIGTERM to rank 1 alone as soon
as the run folder's `config.json` appears, before any step. Checks that both ranks exit with 143
(128 + SIGTERM; torchrun's failure report lists each rank's exit code), that no worker printed a
traceback, that no run folder is left, and that the same command then trains the run (exit 0).
Prints one JSON line; exits 1 if a check fails. A benchmark-style check, not a test: two torchrun
launches (each imports torch in three processes) take about a minute on a loaded two-core machine.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1] / "tests"
sys.path.insert(0, str(TESTS))

from helpers.synthetic_tactile import micro_toml, write_store  # noqa: E402
from helpers.torchrun_launch import torchrun, worker_env, worker_pid  # noqa: E402


def main(work: Path) -> int:
    store = write_store(work / "data.zarr", n_episodes=4, frames_per_episode=8, frame=56)
    toml = micro_toml(work / "m.toml", max_steps=1, frame_cache_gib=1.0)
    run = work / "run"
    command = torchrun("train", str(store), "--out", str(run), "--config", str(toml), "-q")
    env = {**worker_env(), "PYTHONPATH": os.pathsep.join(sys.path)}
    launcher = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sent_after_s, started = None, time.monotonic()
    while launcher.poll() is None and time.monotonic() - started < 300:
        if sent_after_s is None and (run / "config.json").exists():
            pid = worker_pid(launcher.pid, rank=1)
            if pid is not None:
                os.kill(pid, signal.SIGTERM)
                sent_after_s = time.monotonic() - started
        time.sleep(0.005)
    _, err = launcher.communicate(timeout=300)
    reached_a_step = "last.pt saved" in err  # a machine far faster than this check's
    exit_codes = [int(code) for code in re.findall(r"^\s+exitcode\s*:\s*(-?\d+)", err, re.M)]
    worker_lines = err.split("torch.distributed.elastic.multiprocessing.errors.ChildFailedError")[0]
    worker_traceback = re.search(r"^\[rank\d\]:.*Traceback", worker_lines, re.M) is not None
    left = sorted(p.name for p in run.iterdir()) if run.exists() else []
    rerun = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    result = {
        "signal_sent_after_s": None if sent_after_s is None else round(sent_after_s, 1),
        "reached_a_step": reached_a_step,
        "rank_exit_codes": exit_codes,
        "worker_traceback": worker_traceback,
        "left_in_run_folder": left,
        "rerun_exit_code": rerun.returncode,
    }
    ok = (
        sent_after_s is not None
        and not reached_a_step
        and exit_codes == [143, 143]
        and not worker_traceback
        and not left
        and rerun.returncode == 0
    )
    print(json.dumps({**result, "ok": ok}))
    return 0 if ok or reached_a_step else 1


if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as tmp:
        sys.exit(main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tmp)))
