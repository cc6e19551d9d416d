"""feltcli.base.distributed without a process group: the torchrun environment, devices, timeouts, errors."""

from __future__ import annotations

import pytest

from feltcli.base.distributed import (
    DEFAULT_TIMEOUT_S,
    SINGLE_PROCESS,
    DistContext,
    PeerFailed,
    ReportedByRankZero,
    _error_from,
    _failure,
    context_from_env,
    every_rank_agrees,
    named_by_rank,
    on_rank,
    rank_device,
    run_everywhere,
    run_on_main,
    timeout_seconds,
)
from feltcli.base.errors import ConfigError, FeltError, InputError, StoreError

TORCHRUN_ENV = {
    "RANK": "3",
    "WORLD_SIZE": "4",
    "LOCAL_RANK": "1",
    "LOCAL_WORLD_SIZE": "2",
    "MASTER_ADDR": "node0",
    "MASTER_PORT": "29500",
}


def test_a_plain_process_is_a_single_process_run() -> None:
    assert context_from_env({}) is SINGLE_PROCESS
    assert context_from_env({"WORLD_SIZE": "1", "RANK": "0"}) is SINGLE_PROCESS  # torchrun --nproc 1
    assert not SINGLE_PROCESS.is_distributed and SINGLE_PROCESS.is_main


def test_the_torchrun_variables_give_rank_and_local_rank() -> None:
    ctx = context_from_env(TORCHRUN_ENV)
    assert (ctx.rank, ctx.world_size, ctx.local_rank, ctx.local_world_size) == (3, 4, 1, 2)
    assert ctx.is_distributed and not ctx.is_main and ctx.describe() == "rank 3/4"


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"RANK": "4"}, "inconsistent torchrun environment"),
        ({"WORLD_SIZE": "four"}, r"\$WORLD_SIZE='four' is not an integer"),
        ({"MASTER_PORT": ""}, r"\$MASTER_PORT is not set for a 4-process run"),
    ],
)
def test_a_broken_torchrun_environment_is_a_config_error(changes: dict[str, str], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        context_from_env({**TORCHRUN_ENV, **changes})


def test_each_process_takes_the_gpu_of_its_local_rank() -> None:
    ctx = DistContext(rank=3, world_size=4, local_rank=1, local_world_size=2)
    assert rank_device("cuda", ctx) == "cuda:1" and rank_device("cpu", ctx) == "cpu"
    with pytest.raises(ConfigError, match="every process would use it.*--device cuda"):
        rank_device("cuda:0", ctx)
    assert rank_device("cuda:0", DistContext(1, 2, 0, 1)) == "cuda:0"  # one process per node: as asked
    assert rank_device("cuda:0", SINGLE_PROCESS) == "cuda:0"


def test_the_collective_timeout_comes_from_the_environment() -> None:
    assert timeout_seconds({}) == DEFAULT_TIMEOUT_S == 1800.0
    assert timeout_seconds({"FELT_DIST_TIMEOUT_S": "90"}) == 90.0
    with pytest.raises(ConfigError, match="positive number of seconds"):
        timeout_seconds({"FELT_DIST_TIMEOUT_S": "-1"})


def test_errors_name_the_rank_that_saw_them() -> None:
    error = on_rank(StoreError("chunk 7 is unreadable", path="s.zarr", hint="re-sync"), DistContext(1, 2))
    assert isinstance(error, StoreError)
    assert error.one_line() == "s.zarr: rank 1/2: chunk 7 is unreadable (re-sync)"
    assert on_rank(InputError("x"), SINGLE_PROCESS).one_line() == "x"


def test_a_peers_error_crosses_ranks_with_its_class_path_and_hint() -> None:
    sent = _failure(InputError("has no RGB key", path="a.zarr", hint="use --rgb-key"))
    received = _error_from(sent, rank=1, world_size=2)
    assert type(received) is InputError
    assert received.one_line() == "a.zarr: rank 1/2: has no RGB key (use --rgb-key)"
    assert _error_from(sent, rank=0, world_size=2).one_line() == "a.zarr: has no RGB key (use --rgb-key)"
    bug = _error_from(_failure(ZeroDivisionError("division by zero")), rank=1, world_size=2)
    assert isinstance(bug, PeerFailed) and "ZeroDivisionError" in bug.problem
    assert issubclass(ReportedByRankZero, FeltError)


def test_single_process_helpers_just_call_the_function() -> None:
    assert run_everywhere(SINGLE_PROCESS, lambda: 7) == 7
    assert run_on_main(SINGLE_PROCESS, lambda: "plan") == "plan"
    with pytest.raises(InputError):
        run_on_main(SINGLE_PROCESS, lambda: (_ for _ in ()).throw(InputError("bad")))


def test_a_with_block_of_one_process_runs_as_it_is_and_its_errors_pass_unchanged() -> None:
    ran = []
    with every_rank_agrees(SINGLE_PROCESS):
        ran.append(1)
    assert ran == [1]
    error = InputError("has no RGB key", path="a.zarr")
    with pytest.raises(InputError) as raised, every_rank_agrees(SINGLE_PROCESS):
        raise error
    assert raised.value is error
    with pytest.raises(InputError) as raised, named_by_rank(SINGLE_PROCESS):
        raise error
    assert raised.value is error and raised.value.one_line() == "a.zarr: has no RGB key"


def test_a_with_block_names_the_rank_of_an_error_only_it_saw() -> None:
    with pytest.raises(StoreError) as raised, named_by_rank(DistContext(1, 2)):
        raise StoreError("chunk 7 is unreadable", path="s.zarr", hint="re-sync")
    assert raised.value.one_line() == "s.zarr: rank 1/2: chunk 7 is unreadable (re-sync)"
    assert isinstance(raised.value.__cause__, StoreError)
    with pytest.raises(ReportedByRankZero) as reported, named_by_rank(DistContext(1, 2)):
        raise ReportedByRankZero("rank 0 failed: x")
    assert reported.value.one_line() == "rank 0 failed: x"
    with pytest.raises(ZeroDivisionError), named_by_rank(DistContext(1, 2)):
        raise ZeroDivisionError("a bug keeps its type")
