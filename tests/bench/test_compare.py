"""bench/compare.py runs each of two commits from its own worktree, alternately, and compares."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

COMPARE = Path(__file__).resolve().parents[2] / "bench" / "compare.py"


def git(repo: Path, *args: str) -> str:
    run = subprocess.run(["git", *args], cwd=repo, check=True, capture_output=True, text=True)
    return run.stdout.strip()


def test_compare_runs_both_versions_alternately_and_reports_their_figures(tmp_path: Path) -> None:
    repo = tmp_path / "repo"
    (repo / "bench").mkdir(parents=True)
    (repo / "src" / "toy").mkdir(parents=True)
    shutil.copy(COMPARE, repo / "bench" / "compare.py")
    git(repo, "init", "-q")
    git(repo, "config", "user.email", "t@example.com")
    git(repo, "config", "user.name", "t")
    # The command imports the version's own package from src/ (PYTHONPATH) and runs its own script.
    (repo / "bench" / "figure.py").write_text("import toy\nprint(f'speed {toy.SPEED} frames/s')\n")
    (repo / "src" / "toy" / "__init__.py").write_text("SPEED = 100\n")
    git(repo, "add", "-A")
    git(repo, "commit", "-qm", "old")
    old = git(repo, "rev-parse", "HEAD")
    (repo / "src" / "toy" / "__init__.py").write_text("SPEED = 150\n")
    git(repo, "commit", "-qam", "new")
    run = subprocess.run(
        [sys.executable, "bench/compare.py", old, "HEAD", "--rounds", "2", "--figure", r"speed ([0-9.]+)",
         "--", "{python}", "bench/figure.py"],
        cwd=repo, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    runs = [line.split()[2] for line in run.stdout.splitlines() if line.startswith("run ")]
    assert runs == ["old", "new", "new", "old"]  # ABBA
    assert f"old {old[:10]}  median 100  (100, 100)" in run.stdout
    assert "median 150  (150, 150)" in run.stdout
    assert "new / old 1.500" in run.stdout
    assert "machine: " in run.stdout and "cores" in run.stdout
    assert git(repo, "worktree", "list").count("\n") == 0  # the temporary worktrees are gone


def test_compare_stops_with_the_failing_side_named(tmp_path: Path) -> None:
    repo = tmp_path / "repo"
    (repo / "bench").mkdir(parents=True)
    shutil.copy(COMPARE, repo / "bench" / "compare.py")
    git(repo, "init", "-q")
    git(repo, "config", "user.email", "t@example.com")
    git(repo, "config", "user.name", "t")
    (repo / "bench" / "figure.py").write_text("raise SystemExit(3)\n")
    git(repo, "add", "-A")
    git(repo, "commit", "-qm", "broken")
    run = subprocess.run(
        [sys.executable, "bench/compare.py", "HEAD", "HEAD", "--rounds", "1",
         "--", "{python}", "bench/figure.py"],
        cwd=repo, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode != 0
    assert "old (" in run.stderr and "exited 3" in run.stderr
