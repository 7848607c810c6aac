"""benchmarks/gpu_check.py, the check a session with a GPU runs: its CPU side end to end for one
algorithm (so that the script works when a GPU comes), and its reading of a run's metrics."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def gpu_check():
    spec = importlib.util.spec_from_file_location("gpu_check", ROOT / "benchmarks" / "gpu_check.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_steps_per_second_spans_the_first_to_the_last_logged_batch(gpu_check, tmp_path):
    rows = [
        {"steps": 1000, "time/elapsed": 10.0},
        {"eval/win_rate": 1.0},  # an evaluation row has no steps
        {"steps": 3000, "time/elapsed": 14.0},
    ]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert gpu_check.steps_per_second(tmp_path) == 500.0
    online = [{"steps": 5, "time/elapsed": 1.0}, {"online/steps": 64, "time/elapsed": 2.0}]
    online += [{"online/steps": 128, "time/elapsed": 4.0}]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in online))
    assert gpu_check.steps_per_second(tmp_path) == 32.0  # the fine-tuning's env steps


def test_the_cpu_side_trains_and_reports(gpu_check, tmp_path):
    report = gpu_check.main(
        ["--devices", "cpu", "--algos", "ppo", "--skip-tests"] + ["--out", str(tmp_path)]
    )
    (run,) = report["runs"]
    assert run["algo"] == "ppo" and run["device"] == "cpu" and run["rc"] == 0, run
    assert run["steps_per_s"] > 0
    assert json.loads((tmp_path / "gpu_check.json").read_text())["runs"] == report["runs"]
    assert "learning_tests" not in report
