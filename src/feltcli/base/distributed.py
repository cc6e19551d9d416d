"""Multi-process runs launched by ``torchrun``: the process group, collectives, who reports what.

``torchrun --nproc-per-node N -m feltcli train|augment ...`` starts N copies of the command with
``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, ``LOCAL_WORLD_SIZE``, ``MASTER_ADDR`` and ``MASTER_PORT``
in their environment (the same on a SLURM cluster with ``srun torchrun ...``). :func:`setup` reads
them and joins the default process group: NCCL for CUDA tensors (with Gloo for CPU objects) on a
GPU, Gloo on the CPU. Without ``WORLD_SIZE`` (or with 1) nothing is initialised and every helper here
is a no-op, so single-process runs are exactly what they were.

Failures. Every collective has a timeout (``$FELT_DIST_TIMEOUT_S``, default 30 min, torch's own
default for Gloo), so a rank that stops answering is an error on the others, never a silent hang;
``torchrun`` itself stops the other ranks as soon as one exits with an error. A user error
(:class:`~feltcli.base.errors.FeltError`) is printed once, by rank 0: the other ranks raise
:class:`ReportedByRankZero`, which the CLI turns into a quiet exit with the same code.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import timedelta
from typing import Any, TypeVar

import torch
import torch.distributed as dist

from feltcli.base.errors import ConfigError, FeltError

T = TypeVar("T")

TIMEOUT_ENV = "FELT_DIST_TIMEOUT_S"
DEFAULT_TIMEOUT_S = 1800.0
"""Collective timeout: torch's default for Gloo. A rank that died is usually noticed much sooner
(closed connections, torchrun's worker monitor); the timeout bounds what remains (a hung node)."""
PATIENT_TIMEOUT_S = 24 * 3600.0
"""For ranks waiting while rank 0 prepares (``felt augment --output`` copies a whole store first)."""


class ReportedByRankZero(FeltError):
    """This rank stops because of an error that rank 0 reports: the CLI exits quietly on this rank."""


class PeerFailed(FeltError):
    """Another rank failed with a bug (it prints its own traceback); this rank stops too."""


@dataclass(frozen=True)
class DistContext:
    """Where this process stands in a torchrun job (``world_size == 1``: a plain single process)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    local_world_size: int = 1

    @property
    def is_distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Rank 0: the only one that writes checkpoints, logs, store metadata, and prints."""
        return self.rank == 0

    def describe(self) -> str:
        return f"rank {self.rank}/{self.world_size}"


SINGLE_PROCESS = DistContext()

_patient_group: Any = None


def _env_int(env: Mapping[str, str], name: str, default: int) -> int:
    value = env.get(name)
    if value is None or value == "":
        return default
    try:
        return int(value)
    except ValueError:
        raise ConfigError(
            f"${name}={value!r} is not an integer", hint="launch with torchrun, which sets it"
        ) from None


def context_from_env(environ: Mapping[str, str] | None = None) -> DistContext:
    """The torchrun variables of this process, checked; a plain process gets :data:`SINGLE_PROCESS`."""
    env = os.environ if environ is None else environ
    world_size = _env_int(env, "WORLD_SIZE", 1)
    rank = _env_int(env, "RANK", 0)
    local_rank = _env_int(env, "LOCAL_RANK", rank)
    local_world_size = _env_int(env, "LOCAL_WORLD_SIZE", world_size)
    if world_size < 1 or not 0 <= rank < world_size or not 0 <= local_rank < max(local_world_size, 1):
        raise ConfigError(
            f"inconsistent torchrun environment: RANK={rank} WORLD_SIZE={world_size} "
            f"LOCAL_RANK={local_rank} LOCAL_WORLD_SIZE={local_world_size}",
            hint="launch with torchrun (or srun torchrun), which sets these",
        )
    if world_size == 1:
        return SINGLE_PROCESS
    for name in ("MASTER_ADDR", "MASTER_PORT"):
        if not env.get(name):
            raise ConfigError(
                f"${name} is not set for a {world_size}-process run", hint="launch with torchrun"
            )
    return DistContext(rank, world_size, local_rank, local_world_size)


def timeout_seconds(environ: Mapping[str, str] | None = None) -> float:
    env = os.environ if environ is None else environ
    value = env.get(TIMEOUT_ENV)
    if not value:
        return DEFAULT_TIMEOUT_S
    try:
        seconds = float(value)
    except ValueError:
        seconds = -1.0
    if seconds <= 0:
        raise ConfigError(f"${TIMEOUT_ENV}={value!r} must be a positive number of seconds")
    return seconds


def rank_device(device: str, ctx: DistContext) -> str:
    """The device of this rank: ``cuda`` means ``cuda:LOCAL_RANK`` (one GPU per process).

    An explicit ``cuda:N`` is refused when several processes share a node: they would all use GPU N.
    """
    if not ctx.is_distributed or not device.startswith("cuda"):
        return device
    if device == "cuda":
        return f"cuda:{ctx.local_rank}"
    if ctx.local_world_size > 1:
        raise ConfigError(
            f"--device {device} with {ctx.local_world_size} processes per node: every process would use it",
            hint="pass --device cuda: each process takes the GPU of its LOCAL_RANK",
        )
    return device


def setup(device: str = "cpu", *, environ: Mapping[str, str] | None = None) -> DistContext:
    """Join the torchrun job this process belongs to (a no-op for a single process); idempotent."""
    global _patient_group
    ctx = context_from_env(environ)
    if not ctx.is_distributed or dist.is_initialized():
        return ctx
    if not dist.is_available():
        raise ConfigError("this torch build has no torch.distributed", hint="install a standard torch build")
    timeout = timedelta(seconds=timeout_seconds(environ))
    device_id = None
    if rank_device(device, ctx).startswith("cuda"):
        if not torch.cuda.is_available():
            raise ConfigError(f"--device {device} but CUDA is not available", hint="use --device cpu")
        device_id = torch.device(rank_device(device, ctx))
        torch.cuda.set_device(device_id)
        backend = "cpu:gloo,cuda:nccl"
    else:
        backend = "gloo"
    dist.init_process_group(backend=backend, timeout=timeout, device_id=device_id)
    _patient_group = dist.new_group(backend="gloo", timeout=timedelta(seconds=PATIENT_TIMEOUT_S))
    return ctx


def teardown() -> None:
    """Leave the process group (safe to call when none was joined)."""
    global _patient_group
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()
    _patient_group = None


# ---------------------------------------------------------------------- collectives
def barrier(ctx: DistContext) -> None:
    if ctx.is_distributed:
        dist.barrier()


def all_reduce_sum(ctx: DistContext, tensor: torch.Tensor) -> torch.Tensor:
    """Sum ``tensor`` over ranks in place (returned for chaining); unchanged for a single process."""
    if ctx.is_distributed:
        dist.all_reduce(tensor, op=dist.ReduceOp.SUM)
    return tensor


def broadcast_object(ctx: DistContext, value: T | None, *, patient: bool = False) -> T:
    """Rank 0's ``value`` on every rank. ``patient``: wait up to a day (rank 0 may be copying a store)."""
    if not ctx.is_distributed:
        return value  # type: ignore[return-value]
    box = [value]
    dist.broadcast_object_list(box, src=0, group=_patient_group if patient else None)
    return box[0]  # type: ignore[return-value]


def all_gather_object(ctx: DistContext, value: T, *, patient: bool = False) -> list[T]:
    if not ctx.is_distributed:
        return [value]
    out: list[Any] = [None] * ctx.world_size
    dist.all_gather_object(out, value, group=_patient_group if patient else None)
    return out


# ---------------------------------------------------------------------- failures
def on_rank(exc: FeltError, ctx: DistContext) -> FeltError:
    """The same error with ``rank R/W:`` in front, for a failure only this rank saw."""
    if not ctx.is_distributed or isinstance(exc, ReportedByRankZero | PeerFailed):
        return exc
    return type(exc)(f"{ctx.describe()}: {exc.problem}", path=exc.path, hint=exc.hint)


def _failure(exc: Exception) -> dict[str, Any]:
    if isinstance(exc, FeltError):
        return {
            "felt": True,
            "type": type(exc).__name__,
            "problem": exc.problem,
            "path": exc.path,
            "hint": exc.hint,
        }
    return {"felt": False, "type": type(exc).__name__, "problem": str(exc)}


def _error_from(failure: dict[str, Any], rank: int, world_size: int) -> FeltError:
    if not failure["felt"]:
        return PeerFailed(f"rank {rank}/{world_size} failed with {failure['type']} (its traceback is above)")
    classes = {cls.__name__: cls for cls in _felt_error_classes()}
    cls = classes.get(failure["type"], FeltError)
    prefix = "" if rank == 0 else f"rank {rank}/{world_size}: "
    return cls(prefix + failure["problem"], path=failure["path"], hint=failure["hint"])


def _felt_error_classes() -> list[type[FeltError]]:
    found: list[type[FeltError]] = [FeltError]
    for cls in found:
        found.extend(c for c in cls.__subclasses__() if c not in found)
    return found


def run_everywhere(ctx: DistContext, fn: Callable[[], T]) -> T:
    """Run ``fn`` on every rank, then agree: if it failed anywhere, it fails everywhere, reported once.

    Rank 0 raises its own error, else the first failed peer's (prefixed with that rank); the other
    ranks raise :class:`ReportedByRankZero`. A bug (not a FeltError) keeps its traceback on its rank.
    """
    with every_rank_agrees(ctx):
        result = fn()
    return result


@contextmanager
def every_rank_agrees(ctx: DistContext) -> Iterator[None]:
    """:func:`run_everywhere` as a ``with`` block: the block runs on every rank, then the ranks agree."""
    if not ctx.is_distributed:
        yield
        return
    error: Exception | None = None
    try:
        yield
    except Exception as exc:  # shared with the others before raising, so no rank waits forever
        error = exc
    failures = all_gather_object(ctx, None if error is None else _failure(error), patient=True)
    _raise_agreed(ctx, error, failures)


@contextmanager
def named_by_rank(ctx: DistContext) -> Iterator[None]:
    """A :class:`FeltError` only this rank saw leaves the block with ``rank R/W:`` in front
    (:func:`on_rank`)."""
    try:
        yield
    except FeltError as exc:
        error = on_rank(exc, ctx)
        if error is exc:
            raise
        raise error from exc


def run_on_main(ctx: DistContext, fn: Callable[[], T]) -> T:
    """Run ``fn`` on rank 0 only and hand its result to every rank (which wait patiently for it)."""
    if not ctx.is_distributed:
        return fn()
    if ctx.is_main:
        try:
            result = fn()
        except Exception as exc:
            broadcast_object(ctx, {"ok": False, "failure": _failure(exc)}, patient=True)
            raise
        broadcast_object(ctx, {"ok": True, "result": result}, patient=True)
        return result
    message: dict[str, Any] = broadcast_object(ctx, None, patient=True)
    if not message["ok"]:
        raise ReportedByRankZero(f"rank 0 failed: {_error_from(message['failure'], 0, ctx.world_size)}")
    return message["result"]  # type: ignore[no-any-return]


def _raise_agreed(ctx: DistContext, own: Exception | None, failures: list[dict[str, Any] | None]) -> None:
    failed = [(rank, f) for rank, f in enumerate(failures) if f is not None]
    if not failed:
        return
    if own is not None and (ctx.is_main or not isinstance(own, FeltError)):
        raise own  # rank 0's own error; a bug anywhere keeps its traceback
    first_rank, first = failed[0]
    error = _error_from(first, first_rank, ctx.world_size)
    if ctx.is_main:
        raise error
    raise ReportedByRankZero(str(error)) from own


__all__ = [
    "DEFAULT_TIMEOUT_S",
    "SINGLE_PROCESS",
    "TIMEOUT_ENV",
    "DistContext",
    "PeerFailed",
    "ReportedByRankZero",
    "all_gather_object",
    "all_reduce_sum",
    "barrier",
    "broadcast_object",
    "context_from_env",
    "every_rank_agrees",
    "named_by_rank",
    "on_rank",
    "rank_device",
    "run_everywhere",
    "run_on_main",
    "setup",
    "teardown",
    "timeout_seconds",
]
