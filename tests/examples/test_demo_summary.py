"""examples/demo_summary.py: the closing table of `make demo`, read from `felt metrics --json` files."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import pytest

SCRIPT = Path(__file__).parents[2] / "examples" / "demo_summary.py"
spec = importlib.util.spec_from_file_location("demo_summary", SCRIPT)
assert spec is not None and spec.loader is not None
demo_summary = importlib.util.module_from_spec(spec)
spec.loader.exec_module(demo_summary)


def _metrics(path: Path, **values: float) -> Path:
    overall = {key: {"value": value, "ci": [value, value], "n": 10} for key, value in values.items()}
    path.write_text(json.dumps({"overall": overall}))
    return path


def test_the_table_has_one_row_per_predictor_in_order_and_lpips_only_where_measured(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    zeros = _metrics(tmp_path / "z.json", mae=0.0616, frame_accuracy=0.6058, energy_ratio=0.0,
                     panel_asymmetry_error=0.8004)  # fmt: skip
    model = _metrics(tmp_path / "m.json", mae=0.0323, frame_accuracy=0.9071, energy_ratio=1.1454,
                     panel_asymmetry_error=0.5274, lpips=0.2345)  # fmt: skip
    report = tmp_path / "report" / "index.html"
    assert demo_summary.main([f"zeros={zeros}", f"FELT tiny={model}", "--report", str(report)]) == 0
    out = capsys.readouterr().out
    assert out.index("zeros") < out.index("FELT tiny")
    zeros_line = next(line for line in out.splitlines() if "zeros" in line and "0.0616" in line)
    model_line = next(line for line in out.splitlines() if "FELT tiny" in line)
    assert "n/a" in zeros_line and "0.2345" not in zeros_line
    for figure in ("0.0323", "0.9071", "1.145", "0.5274", "0.2345"):
        assert figure in model_line
    assert f"visual report: {report}" in out.replace("\n", "")
    assert math.isnan(demo_summary.read_figures(zeros)["lpips"])


def test_an_unreadable_metrics_file_is_one_error_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert demo_summary.main([f"zeros={tmp_path / 'missing.json'}"]) == 2
    assert "cannot read a metrics file" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        demo_summary.main(["no-equals-sign"])
