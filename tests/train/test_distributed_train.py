"""`torchrun -m feltcli train` on 2 CPU processes (gloo): the same run as one process, kill and resume.

The pure parts (rank slices of a batch, validation shards, the global-batch loss) are checked in
this process; the 2-process runs are real torchrun launches in a subprocess, compared with a
single-process run in this process, one torch thread on both sides (torchrun gives each worker one).
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import zarr

import feltcli.train.ddp as ddp_module
from feltcli.base.distributed import DistContext
from feltcli.base.errors import ConfigError
from feltcli.base.stop_signals import Interrupted, StopRequest
from feltcli.model.checkpoint import read_checkpoint
from feltcli.model.generator import build_model
from feltcli.model.losses import LossConfig, felt_loss
from feltcli.train.data import (
    BatchPlan,
    TactileBatches,
    check_global_batch,
    make_loader,
    split_by_episode,
)
from feltcli.train.ddp import global_batch_loss, leaving_together, stop_between_phases
from feltcli.train.feature_cache import FEATURE_CACHE_ATTR
from feltcli.train.loop import train
from feltcli.train.validation import ModelInput, ValidationSums, evaluate, validation_sums
from helpers import forked_felt
from helpers.synthetic_tactile import micro_config, write_store
from helpers.torchrun_launch import torchrun as torchrun_feltcli
from helpers.torchrun_launch import worker_env, worker_pid

torch.set_num_threads(1)


def torchrun(*args: str, nproc: int = 2, forked: bool = True) -> list[str]:
    return torchrun_feltcli("train", *args, nproc=nproc, forked=forked)


RUN_SETTINGS = {"epochs": 2, "batch_size": 8, "deterministic": True}  # 8 steps per epoch


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_store(
        tmp_path_factory.mktemp("data") / "data.zarr", n_episodes=5, frames_per_episode=16, frame=56
    )


def config_file(path: Path, **train: object) -> Path:
    values = micro_config(augment=True, **{**RUN_SETTINGS, **train}).to_dict()
    path.write_text(json.dumps({k: values[k] for k in ("train", "augment", "encoder", "generator", "loss")}))
    return path


def _rows(run: Path) -> list[dict[str, str]]:
    with (run / "metrics.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def _weights(checkpoint: Path) -> dict[str, torch.Tensor]:
    state = read_checkpoint(checkpoint)
    tensors = {f"model.{k}": v for k, v in state["model"].items()}
    tensors.update({f"ema.{k}": v for k, v in state["ema"].items()})
    return tensors


def assert_same_weights(a: Path, b: Path, atol: float = 1e-5) -> None:
    wa, wb = _weights(a), _weights(b)
    assert wa.keys() == wb.keys()
    for key in wa:
        torch.testing.assert_close(wa[key].float(), wb[key].float(), atol=atol, rtol=0, msg=key)


def assert_same_curve(a: Path, b: Path) -> None:
    ra, rb = _rows(a), _rows(b)
    assert [(r["phase"], r["step"]) for r in ra] == [(r["phase"], r["step"]) for r in rb]
    for x, y in zip(ra, rb, strict=True):
        for column in ("total", "contact", "intensity", "bg", "shape", "mae", "frame_accuracy"):
            if x[column]:
                assert float(y[column]) == pytest.approx(float(x[column]), rel=1e-4, abs=1e-7), column


# ---------------------------------------------------------------------------------- pure parts
@pytest.mark.parametrize("world_size", [2, 4])
def test_rank_slices_cover_each_global_batch_exactly_once(world_size: int) -> None:
    args = {"shuffle": True, "seed": 3, "epoch": 1, "start_batch": 1, "augment": True}
    whole = list(BatchPlan(50, 8, **args))
    parts = [list(BatchPlan(50, 8, **args, rank=r, world_size=world_size)) for r in range(world_size)]
    assert all(len(p) == len(whole) == 5 for p in parts)
    for b, batch in enumerate(whole):
        slices = [p[b] for p in parts]
        assert np.concatenate([s.frames for s in slices]).tolist() == batch.frames.tolist()
        assert [s.offset for s in slices] == [r * 8 // world_size for r in range(world_size)]
        assert all(s.seed == batch.seed and s.global_size == 8 for s in slices)


def test_validation_shards_are_whole_batches_of_the_single_process_plan() -> None:
    whole = [r.frames.tolist() for r in BatchPlan(19, 4, shuffle=False)]  # 5 batches, the last of 3
    for world_size in (2, 3, 8):
        shards = [
            [
                r.frames.tolist()
                for r in BatchPlan(19, 4, shuffle=False, rank=k, world_size=world_size, shard="batches")
            ]  # fmt: skip
            for k in range(world_size)
        ]
        assert sum(shards, []) == whole  # contiguous blocks, in order, each batch once
        assert max(map(len, shards)) - min(map(len, shards)) <= 1


def test_a_batch_that_does_not_divide_by_the_world_size_is_refused() -> None:
    with pytest.raises(ConfigError, match="batch size 10 is not divisible by the 4 processes") as info:
        check_global_batch(100, 10, 4)
    assert "--batch-size 8" in str(info.value)
    with pytest.raises(ConfigError, match="fewer than one global batch"):
        BatchPlan(6, 8, shuffle=True, rank=0, world_size=2)
    check_global_batch(100, 12, 4)


def test_the_global_batch_loss_and_its_gradient_are_the_single_process_ones(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Two simulated ranks: the all-reduce is replaced by the sum of both ranks' vectors."""
    g = torch.Generator().manual_seed(0)
    target = torch.rand(8, 12, 64, generator=g) * (torch.rand(8, 12, 64, generator=g) > 0.8)
    target[:4] *= 3.0  # unequal contact: the ranks' intensity weights and background cells differ
    logits = torch.randn(8, 12, 64, generator=g, requires_grad=True)
    intensity = torch.rand(8, 12, 64, generator=g, requires_grad=True)
    config = LossConfig()
    whole = felt_loss(logits, intensity, target, config)
    reference_grads = torch.autograd.grad(whole.total, [logits, intensity])

    vectors: list[torch.Tensor] = []
    monkeypatch.setattr(ddp_module, "all_reduce_sum", lambda ctx, t: vectors.append(t.clone()) or t)
    halves = [slice(0, 4), slice(4, 8)]
    for part in halves:  # first pass: each rank's own vector
        global_batch_loss(felt_loss(logits[part], intensity[part], target[part], config), target[part],
                          config, DistContext(0, 2, 0, 2), [0.0])  # fmt: skip
    summed = vectors[0] + vectors[1]
    summed[-1] = 1.0  # one rank asked to stop
    monkeypatch.setattr(ddp_module, "all_reduce_sum", lambda ctx, t: summed.clone())
    losses = []
    for rank, part in enumerate(halves):
        loss, logged, flags = global_batch_loss(
            felt_loss(logits[part], intensity[part], target[part], config),
            target[part],
            config,
            DistContext(rank, 2, rank, 2),
            [0.0],
        )
        losses.append(loss)
        assert flags == [1.0]
        for name, value in whole.as_floats().items():
            assert logged[name] == pytest.approx(value, rel=1e-5), name
    mean_over_ranks = (losses[0] + losses[1]) / 2  # what DDP's gradient averaging computes
    grads = torch.autograd.grad(mean_over_ranks, [logits, intensity])
    for got, want in zip(grads, reference_grads, strict=True):
        torch.testing.assert_close(got, want, atol=1e-7, rtol=1e-5)


def _stop(signum: int | None) -> StopRequest:
    stop = StopRequest()
    stop.requested, stop.signum = signum is not None, signum
    return stop


@pytest.mark.parametrize(
    ("sent", "agreed"),
    [
        ((None, signal.SIGTERM), signal.SIGTERM),  # one rank got it: both stop
        ((signal.SIGINT, signal.SIGTERM), signal.SIGINT),  # rank 0's signal for both: one exit code
        ((None, None), None),
    ],
)
def test_a_stop_before_the_steps_is_agreed_by_every_rank_with_one_signal(
    monkeypatch: pytest.MonkeyPatch, sent: tuple[int | None, int | None], agreed: int | None
) -> None:
    """Two simulated ranks: the all-gather hands each rank what both were sent."""
    shared: list[int | None] = []
    monkeypatch.setattr(
        ddp_module, "all_gather_object", lambda ctx, mine, patient=False: shared.append(mine) or list(sent)
    )
    for rank in (0, 1):
        stop = _stop(sent[rank])
        if agreed is None:
            stop_between_phases(stop, DistContext(rank, 2, rank, 2), resumable=False)
            continue
        with pytest.raises(Interrupted) as stopped:
            stop_between_phases(stop, DistContext(rank, 2, rank, 2), resumable=False)
        assert stopped.value.signum == agreed and stopped.value.exit_code == 128 + agreed
        assert not stopped.value.resumable
    assert shared == list(sent)  # each rank gave what it was sent
    with pytest.raises(Interrupted):  # one process: its own request, no collective
        stop_between_phases(_stop(signal.SIGTERM), DistContext(0, 1, 0, 1), resumable=True)
    assert len(shared) == 2


def test_ranks_stopped_leave_together_and_a_failure_does_not_wait(monkeypatch: pytest.MonkeyPatch) -> None:
    waited: list[int] = []
    monkeypatch.setattr(ddp_module, "barrier", lambda ctx: waited.append(ctx.rank))
    before = signal.getsignal(signal.SIGTERM)
    try:
        with pytest.raises(ValueError), leaving_together(DistContext(1, 2, 1, 2)):
            raise ValueError("a failure: the peers learn of it from their collectives")
        assert waited == [] and signal.getsignal(signal.SIGTERM) is before
        with pytest.raises(Interrupted), leaving_together(DistContext(1, 2, 1, 2)):
            raise Interrupted(signal.SIGTERM, resumable=False)
        assert waited == [1]
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_IGN  # torchrun's SIGTERM to the stragglers
    finally:
        signal.signal(signal.SIGTERM, before)  # this test process (and what it starts) as it was


def test_validation_sums_of_the_shards_add_up_to_single_process_evaluate(store: Path) -> None:
    config = micro_config()
    torch.manual_seed(0)
    model = build_model(config.encoder, config.generator, freeze_encoder=False)
    _, val, _ = split_by_episode([store], seed=0)
    data = TactileBatches(val, img_size=config.encoder.img_size)
    args = {
        "device": torch.device("cpu"),
        "precision": "fp32",
        "loss_config": config.loss,
        "inputs": ModelInput(from_tokens=False),
    }
    single = evaluate(model, make_loader(data, BatchPlan(len(val), 5, shuffle=False)), **args)
    shards = [
        validation_sums(
            model,
            make_loader(data, BatchPlan(len(val), 5, shuffle=False, rank=r, world_size=3, shard="batches")),
            **args,
        )  # fmt: skip
        for r in range(3)
    ]
    combined = ValidationSums.from_vector(sum(s.vector() for s in shards)).metrics()
    assert combined.keys() == single.keys() and combined["frames"] == 16
    for key, value in single.items():
        assert combined[key] == pytest.approx(value, rel=1e-12), key


# ---------------------------------------------------------------------------------- torchrun, 2 processes
@pytest.fixture(scope="module")
def runs(store: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The same run (augmentation on) trained by 2 processes under torchrun and by this process."""
    root = tmp_path_factory.mktemp("runs")
    config = config_file(root / "micro.json")
    run = forked_felt.run(
        torchrun(str(store), "--out", str(root / "two"), "--config", str(config),
                 "--json", str(root / "two.json")),
        env=worker_env(), capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    assert (run.stdout + run.stderr).count("felt train: done") == 1  # rank 0 alone reports
    train(micro_config(augment=True, **RUN_SETTINGS), [store], root / "one")
    return {"root": root, "config": config, "two": root / "two", "one": root / "one"}


@pytest.mark.slow
def test_two_processes_train_the_weights_one_process_trains(runs: dict[str, Path]) -> None:
    """Slow: its ``runs`` are a real torchrun launch (forked, helpers/forked_felt, its two workers
    forked from it) and the same run in this process; the kill test below reuses both."""
    assert_same_curve(runs["one"], runs["two"])
    for name in ("last.pt", "best.pt"):
        assert_same_weights(runs["one"] / name, runs["two"] / name)
    # rank 0 alone wrote the run folder, and it holds what a single-process run's holds
    assert sorted(p.name for p in runs["two"].iterdir()) == sorted(p.name for p in runs["one"].iterdir())
    summary = json.loads((runs["root"] / "two.json").read_text())
    assert summary["status"] == "done" and summary["steps"] == 16
    assert summary["best_val"]["frames"] == 16.0  # every validation frame, counted once
    assert (runs["root"] / "latest").resolve() == runs["one"].resolve()  # the newest run


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="finds the worker processes through /proc")
def test_kill_9_one_rank_fails_the_run_clearly_and_resume_finishes_it_exactly(
    store: Path, runs: dict[str, Path]
) -> None:
    """Slow: two torchrun launches (the run killed, then its resume) and a resume in this process; the
    uninterrupted runs it is compared with are the module's ``runs``."""
    run_dir = runs["root"] / "killed"
    launcher = forked_felt.start(
        torchrun(str(store), "--out", str(run_dir), "--config", str(runs["config"])),
        env=worker_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    killed = False
    deadline = time.monotonic() + 90
    try:
        while time.monotonic() < deadline and launcher.poll() is None and not killed:
            if (run_dir / "last.pt").exists():  # written after epoch 1's validation (step 8 of 16)
                pid = worker_pid(launcher.pid, rank=1)
                if pid is not None:
                    os.kill(pid, signal.SIGKILL)
                    killed = True
            time.sleep(0.02)
        _, stderr = launcher.communicate(timeout=60)  # bounded: the others fail, never hang
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert killed, f"the run ended before rank 1 could be killed: {stderr[-3000:]}"
    assert launcher.returncode != 0
    assert "rank      : 1" in stderr and "SIGKILL" in stderr  # torchrun names the dead rank
    stopped_at = read_checkpoint(run_dir / "last.pt")["step"]
    assert 8 <= stopped_at < 16 and not (run_dir / "summary.json").exists()

    single = shutil.copytree(run_dir, runs["root"] / "killed-then-single")  # one process resumes it too
    assert train(None, [store], single, resume=True).steps == 16
    assert_same_weights(runs["one"] / "last.pt", single / "last.pt")

    resumed = forked_felt.run(
        torchrun(str(store), "--out", str(run_dir), "--resume"),
        env=worker_env(), capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert read_checkpoint(run_dir / "last.pt")["step"] == 16
    assert_same_weights(runs["two"] / "last.pt", run_dir / "last.pt", atol=1e-6)
    assert_same_curve(runs["two"], run_dir)


@pytest.mark.slow
def test_feature_cache_is_built_by_both_ranks_and_equals_one_process(store: Path, tmp_path: Path) -> None:
    """Slow: a torchrun launch of its own (a frozen encoder's feature cache, built by both ranks) and
    the same run in this process."""
    config = config_file(tmp_path / "cache.json", freeze_encoder=True, epochs=1)
    two = tmp_path / "two"
    run = forked_felt.run(
        torchrun(str(store), "--out", str(two), "--config", str(config), "--cache-features", "--no-augment"),
        env=worker_env(), capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    settings = {**RUN_SETTINGS, "epochs": 1, "freeze_encoder": True, "cache_features": True}
    train(micro_config(**settings), [store], tmp_path / "one")
    caches = [zarr.open_array(zarr.storage.LocalStore(r / "feature_cache" / "00-data.zarr"), mode="r")
              for r in (tmp_path / "one", two)]  # fmt: skip
    np.testing.assert_array_equal(caches[0][:], caches[1][:])
    assert caches[1].attrs[FEATURE_CACHE_ATTR]["complete"] is True
    assert not (two / "feature_cache" / "00-data.zarr" / ".feltcli_ranges").exists()
    assert_same_weights(tmp_path / "one" / "last.pt", two / "last.pt")


@pytest.mark.slow
def test_a_batch_size_the_processes_cannot_split_is_one_error_printed_once(
    store: Path, tmp_path: Path
) -> None:
    """Slow: a real torchrun launch (three processes importing torch) that the workers refuse; what
    torchrun prints and returns is the behaviour checked."""
    config = config_file(tmp_path / "micro.json")
    run = subprocess.run(
        torchrun(str(store), "--out", str(tmp_path / "run"), "--config", str(config), "--batch-size", "7",
                 forked=False),
        env=worker_env(), capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode != 0
    output = run.stdout + run.stderr
    assert output.count("batch size 7 is not divisible by the 2 processes") == 1, output[-3000:]
    assert "feltcli/" not in output  # no traceback from a worker (torchrun prints its own summary)
    assert "exitcode  : 2" in output  # felt's user-error exit code, on rank 0 (and quietly on rank 1)
    assert not (tmp_path / "run").exists()  # refused before the run folder was made
