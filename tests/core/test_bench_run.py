"""bench/bench_run.py's bookkeeping (the benchmark itself prints figures and is not a test): the issue's steps
from a run's timings_s, and the comparison of two metrics.json."""
import importlib.util
from pathlib import Path

import pytest

SPEC = importlib.util.spec_from_file_location("bench_run", Path(__file__).resolve().parents[2] / "bench" / "bench_run.py")
bench_run = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(bench_run)


def test_step_seconds_sums_the_targeted_steps():
    timings = {"selection": 2.5, "reconstruction": 9.75, "semantics": 5.25, "evaluation": 13.0,
               "reconstruction_steps": {"match": 0.5, "refine": 7.0}}
    steps = bench_run.step_seconds(timings)
    assert steps["select + reconstruct + semantics"] == 17.5
    assert steps["  refine"] == 7.0 and steps["evaluation"] == 13.0
    assert bench_run.step_seconds({"selection": 1.0, "reconstruction": 2.0})["semantics"] == 0.0


def test_compare_names_what_differs_and_leaves_timings_out():
    old = {"psnr": 26.0, "novel_views": [{"ssim": 0.5}], "defects": [{"type": "joint"}], "timings_s": {"a": 1.0}}
    same = bench_run.compare(old, {**old, "timings_s": {"a": 2.0}})
    assert same == ["  3 values against 3; 0 numbers differ, 0 other values differ"]
    lines = bench_run.compare(old, {**old, "psnr": 26.0 * (1 + 1e-8), "defects": [{"type": "pole"}]})
    assert lines[0] == "  3 values against 3; 1 numbers differ, 1 other values differ"
    assert lines[1].startswith("    psnr: 26.0 -> ") and "relative 1.0e-08" in lines[1]
    assert lines[2] == "    defects.0.type: 'joint' -> 'pole'"
    assert bench_run.flat({"a": [1, {"b": 2}]}) == {"a.0": 1, "a.1.b": 2}
    with pytest.raises(KeyError):
        bench_run.step_seconds({})
