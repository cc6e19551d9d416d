"""The `felt` CLI skeleton: help, version, error reporting, start-up imports."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import typer

from feltcli import __version__
from feltcli.base import defaults
from feltcli.cli import app
from helpers.cli import run_felt
from helpers.shared_inputs import built_once


def test_help_lists_every_command(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_felt(["--help"], capsys)
    assert code == 0
    for command in ("sync", "train", "augment", "metrics", "baseline"):
        assert command in out


def test_version_prints_the_package_version(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_felt(["--version"], capsys)
    assert code == 0 and out.strip() == f"felt {__version__}"


def test_python_dash_m_feltcli_is_the_same_cli() -> None:
    out = subprocess.run([sys.executable, "-m", "feltcli", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == f"felt {__version__}"


def test_user_errors_are_one_red_line_and_exit_code_2(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run_felt(["metrics", str(tmp_path / "nope.zarr"), str(tmp_path / "nope2.zarr")], capsys)
    assert code == 2
    assert "error:" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["sync"], "Missing argument"),
        (["sync", "raw", "out.zarr", "--bogus"], "No such option: --bogus"),
        (["sync", "raw", "out.zarr", "--workers", "two"], "Invalid value for '--workers'"),
    ],
)
def test_usage_errors_show_the_usage_and_exit_2_without_a_traceback(
    args: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = run_felt(args, capsys)
    assert code == 2
    assert "Usage: felt sync" in err and message in err and "Traceback" not in err


def test_felt_alone_shows_the_commands_and_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run_felt([], capsys)
    assert code == 2 and "Traceback" not in err
    assert all(command in out for command in ("sync", "train", "augment", "metrics", "baseline"))


def test_the_cli_runs_without_the_click_package() -> None:
    # click is no dependency (typer has its own copy): block it as an install without it would
    code = "import sys; sys.modules['click'] = None; from feltcli.cli import main; main(['sync', '--bogus'])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 2 and "No such option: --bogus" in out.stderr, out.stderr


# What `felt --help` must not import: each costs from ~0.1 s (numpy; pydantic, which typer's type
# coercion of a value imports) to ~2 s (torch) at start-up.
HEAVY_MODULES = (
    "torch", "zarr", "numcodecs", "imagecodecs", "matplotlib", "av", "cv2", "scipy", "numpy", "pydantic"
)  # fmt: skip

# Runs the CLI as `python -m feltcli ARGS` does, for each ARGS in a process forked
# (helpers.forked_probes) from one that has imported only feltcli's start-up path (the interpreter and
# typer start once, not once per command), then reports which heavy modules that process had imported.
IMPORT_PROBE = """
import json, runpy, sys
sys.path.insert(0, sys.argv[1])
from helpers.forked_probes import fork_each
heavy = set(sys.argv[2].split(","))
import feltcli.cli  # what `python -m feltcli` imports first; the children inherit it, so it is counted

def probe(args):
    sys.argv = ["felt", *args]
    try:
        runpy.run_module("feltcli", run_name="__main__", alter_sys=True)
    except SystemExit as exc:
        code = exc.code
    else:
        code = 0
    return {"exit": code, "loaded": sorted({name.split(".")[0] for name in sys.modules} & heavy)}

print(json.dumps(fork_each(json.loads(sys.argv[3]), probe)), file=sys.stderr)
"""


def probe_each(commands: list[list[str]]) -> list[tuple[int, list[str]]]:
    """The exit code of `python -m feltcli ARGS` and the heavy modules it imported, for each ARGS."""
    out = subprocess.run(
        [sys.executable, "-c", IMPORT_PROBE, str(Path(__file__).parents[1]), ",".join(HEAVY_MODULES),
         json.dumps(commands)],  # fmt: skip
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    results = json.loads(out.stderr.strip().splitlines()[-1])
    return [(int(r["exit"] or 0), r["loaded"]) for r in results]


COMMAND_PATHS = (
    [],
    ["sync"],
    ["train"],
    ["augment"],
    ["metrics"],
    ["baseline"],
    ["baseline", "nn"],
    ["baseline", "zeros"],
    ["baseline", "mean-train-frame"],
    ["inspect"],
    ["merge"],
    ["export"],
    ["export", "lerobot"],
    ["latency"],
    ["view"],
    ["select"],
)


@pytest.fixture(scope="module")
def probed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[int, list[str]]]:
    """Every probe of this module, run by one launcher once a run (both xdist workers read it): each
    `--help`, `--version`, and a `felt sync` that loads its pipeline before it refuses the input."""

    def build(folder: Path) -> None:
        commands = {" ".join(c): [*c, "--help"] for c in COMMAND_PATHS}
        commands["--version"] = ["--version"]
        commands["sync RAW OUT"] = ["sync", str(folder / "no_raw"), str(folder / "out.zarr")]
        probes = dict(zip(commands, probe_each(list(commands.values())), strict=True))
        (folder / "probes.json").write_text(json.dumps(probes))

    folder = built_once(tmp_path_factory, "cli_import_probes", build)
    probes = json.loads((folder / "probes.json").read_text())
    return {command: (code, loaded) for command, (code, loaded) in probes.items()}


@pytest.mark.parametrize("command", COMMAND_PATHS, ids=lambda c: " ".join(["felt", *c, "--help"]))
def test_help_imports_no_core_module(command: list[str], probed: dict[str, tuple[int, list[str]]]) -> None:
    assert probed[" ".join(command)] == (0, [])


def test_version_imports_no_core_module(probed: dict[str, tuple[int, list[str]]]) -> None:
    assert probed["--version"] == (0, [])


def test_a_command_that_runs_imports_its_core_module(probed: dict[str, tuple[int, list[str]]]) -> None:
    # the probe does see imports: `felt sync` itself loads the sync pipeline before it refuses the input
    code, loaded = probed["sync RAW OUT"]
    assert code == 2
    assert {"zarr", "cv2", "av", "numpy"} <= set(loaded)


def test_import_feltcli_is_light() -> None:
    code = "import sys, feltcli; print(sorted({m.split('.')[0] for m in sys.modules} & set(sys.argv[1:])))"
    out = subprocess.run(
        [sys.executable, "-c", code, *HEAVY_MODULES], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "[]"


# Help that reads right (issue 18): flags take no value, positionals are upper-case names, and each
# help shows one example line that parses as written.
USAGE = {
    "felt": "felt [OPTIONS] COMMAND [ARGS]...",
    "felt sync": "felt sync [OPTIONS] RAW OUT",
    "felt train": "felt train [OPTIONS] DATA...",
    "felt augment": "felt augment [OPTIONS] STORE",
    "felt metrics": "felt metrics [OPTIONS] PRED GT",
    "felt baseline": "felt baseline [OPTIONS] COMMAND [ARGS]...",
    "felt baseline nn": "felt baseline nn [OPTIONS] TRAIN TARGET",
    "felt baseline zeros": "felt baseline zeros [OPTIONS] TARGET",
    "felt baseline mean-train-frame": "felt baseline mean-train-frame [OPTIONS] TRAIN TARGET",
    "felt inspect": "felt inspect [OPTIONS] STORE",
    "felt merge": "felt merge [OPTIONS] STORES...",
    "felt export": "felt export [OPTIONS] COMMAND [ARGS]...",
    "felt export lerobot": "felt export lerobot [OPTIONS] STORE OUT_DIR",
    "felt latency": "felt latency [OPTIONS] RAW",
    "felt view": "felt view [OPTIONS] DATA",
    "felt select": "felt select [OPTIONS] STORE OUT",
}
EXAMPLE_LINE = re.compile(r"^\s*Example: (felt .*?)\s*$", re.MULTILINE)


def help_text(command: list[str], capsys: pytest.CaptureFixture[str], width: int = 200) -> str:
    with pytest.MonkeyPatch.context() as env:
        env.setenv("COLUMNS", str(width))  # one help row per line
        code, out, _ = run_felt([*command, "--help"], capsys)
    assert code == 0
    return out


def click_command(path: list[str], root: Any) -> Any:
    command = root
    for name in path:
        command = command.commands[name]
    return command


def test_usage_lines_name_the_positionals_in_upper_case() -> None:
    assert sorted(USAGE) == sorted(" ".join(["felt", *c]) for c in COMMAND_PATHS)


@pytest.mark.parametrize("command", COMMAND_PATHS, ids=lambda c: " ".join(["felt", *c]))
def test_help_shows_flags_without_a_value_and_positionals_upper_case(
    command: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    out = help_text(command, capsys)
    assert f"Usage: {USAGE[' '.join(['felt', *command])]}" in out
    assert "<bool>" not in out and "{" not in out
    cmd = click_command(command, typer.main.get_command(app))
    params = cmd.get_params(typer.Context(cmd))
    for param in params:
        if param.param_type_name == "argument":
            assert re.search(rf"│ +\* +{param.name.upper()}(\.\.\.)? +<", out), param.name
            continue
        long = next(o for o in param.opts if o.startswith("--"))
        row = next(line for line in out.splitlines() if re.match(rf"\s*│\s*(\*\s+)?{long}\s", line))
        after = row.split(long, 1)[1].split()
        after = after[1:] if after and re.fullmatch(r"-\w", after[0]) else after
        takes_value = not getattr(param, "is_flag", False)
        assert after[0].startswith("<") == takes_value, row


@pytest.mark.parametrize("command", COMMAND_PATHS, ids=lambda c: " ".join(["felt", *c]))
def test_each_help_has_one_example_that_parses_as_written(
    command: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    examples = EXAMPLE_LINE.findall(help_text(command, capsys))
    assert len(examples) == 1, examples
    example = examples[0]
    assert len("Example: " + example) <= 78, "the line wraps in an 80-column terminal"
    args = shlex.split(example)[1:]
    assert args[: len(command)] == command

    # parse it with the real options, every command's body replaced by a recorder
    root = typer.main.get_command(app)
    ran: list[tuple[str, dict[str, Any]]] = []
    leaves = [c for c in COMMAND_PATHS if c and not hasattr(click_command(c, root), "commands")]
    for leaf in leaves:
        click_command(leaf, root).callback = lambda _name=" ".join(leaf), **params: ran.append(
            (_name, params)
        )
    assert root.main(args=args, prog_name="felt", standalone_mode=False) in (None, 0)
    assert len(ran) == 1 and args[: len(ran[0][0].split())] == ran[0][0].split()


def test_an_example_with_a_wrong_option_would_fail_to_parse() -> None:
    root = typer.main.get_command(app)
    click_command(["sync"], root).callback = lambda **params: None
    with pytest.raises(typer.TyperException, match="No such option"):
        root.main(args=["sync", "raw/", "out.zarr", "--worker", "2"], prog_name="felt", standalone_mode=False)


def test_train_help_lists_the_presets_precisions_and_ablations_train_accepts() -> None:
    from feltcli.model.generator import ABLATIONS
    from feltcli.train.loop import PRECISIONS, PRESETS

    assert (defaults.TRAIN_PRESETS, defaults.TRAIN_PRECISIONS, defaults.ABLATIONS) == (
        PRESETS,
        PRECISIONS,
        ABLATIONS,
    )


def test_train_help_shows_each_presets_defaults_and_they_are_the_presets() -> None:
    from feltcli.train.config import preset_config

    for name, shown in defaults.TRAIN_PRESET_DEFAULTS.items():
        tc = preset_config(name).train
        assert shown == {"epochs": tc.epochs, "batch_size": tc.batch_size, "lr": tc.lr}, name


def test_train_help_names_the_preset_defaults_and_one_device_default(
    capsys: pytest.CaptureFixture[str],
) -> None:
    # issue 27, case 5: no default for --epochs / --batch-size / --lr; augment's --device was cpu
    text = " ".join(help_text(["train"], capsys).split())
    assert "Training epochs. [default: 7 (tiny), 40 (paper)]" in text
    assert "[default: 16 (tiny), 128 (paper)]" in text and "[default: 0.002 (tiny), 0.0002 (paper)]" in text
    augment = " ".join(help_text(["augment"], capsys).split())
    assert "[default: auto]" in augment and "[default: auto]" in text
    for command in (["metrics"], ["baseline", "nn"]):  # one device default everywhere
        assert "--device" in help_text(command, capsys)
        assert "[default: auto]" in " ".join(help_text(command, capsys).split())


@pytest.mark.parametrize(
    "command",
    ["sync", "train", "augment", "merge", "select", "export lerobot", "metrics", "latency", "view",
     "baseline nn", "baseline zeros", "baseline mean-train-frame"],
)  # fmt: skip
def test_every_long_command_takes_quiet(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert "--quiet" in help_text(command.split(), capsys)
