"""Smoke tests of `cellbot bench`: the suite resolves, failures become skipped rows, the report reads back.

No benchmark figure is checked (nothing is asserted about speed); only the collector.
"""

from __future__ import annotations

import importlib
import io
import json
import pkgutil

import numpy as np
import pytest
from rich.console import Console

from cellbot import bench
from cellbot.cli import main


@pytest.mark.parametrize("item", bench.SUITE, ids=lambda b: b.name)
def test_every_suite_entry_names_a_benchmark_function(item):
    module, name = item.function.split(":")
    assert name.startswith("bench_")
    assert callable(getattr(importlib.import_module(module), name))
    assert item.figures, "a benchmark without headline figures prints nothing"


def test_every_benchmark_function_is_in_the_suite():
    """A bench_ function `cellbot bench` does not run is dead code: list it in host/bench.py or remove it."""
    import cellbot
    import cellbot.sim

    listed = {b.function for b in bench.SUITE}
    modules = [
        name
        for package in (cellbot, cellbot.sim)  # the simulator's folder is not below the host's
        for _, name, _ in pkgutil.walk_packages(package.__path__, f"{package.__name__}.")
        if name.rsplit(".", 1)[-1].endswith("benchmarks")
    ]
    assert {"cellbot.dashboard.benchmarks", "cellbot.sim.avr_benchmarks"} <= set(modules)
    unlisted = [
        f"{module}:{name}"
        for module in modules
        for name in vars(importlib.import_module(module))
        if name.startswith("bench_") and f"{module}:{name}" not in listed
    ]
    assert unlisted == []


def test_suite_names_are_unique_and_selectable():
    names = [b.name for b in bench.SUITE]
    assert len(set(names)) == len(names)
    assert [b.name for b in bench.select(["vision_roi", "controller_step"])] == [
        "controller_step",
        "vision_roi",
    ]
    with pytest.raises(ValueError, match="unknown benchmark nope; the suite has: controller_step"):
        bench.select(["nope"])


@pytest.mark.parametrize(
    "function, reason",
    [
        ("cellbot.no_such_module:bench_x", "ModuleNotFoundError"),
        ("cellbot.bench:bench_missing", "AttributeError"),
    ],
)
def test_a_benchmark_that_cannot_run_is_skipped_with_the_reason(function, reason):
    outcome = bench.run(bench.Benchmark("broken", "broken", function, ()), quick=True)
    assert outcome.status == "skipped" and outcome.reason.startswith(reason)


def test_a_benchmark_that_raises_is_skipped_and_quick_skips_are_not_run(monkeypatch):
    def explode(quick):
        raise RuntimeError("harness missing: build sim/avr")

    monkeypatch.setattr(bench, "bench_explode", explode, raising=False)
    outcome = bench.run(bench.Benchmark("x", "x", "cellbot.bench:bench_explode", ()), quick=False)
    assert (outcome.status, outcome.reason) == ("skipped", "RuntimeError: harness missing: build sim/avr")
    slow = bench.Benchmark("x", "x", "cellbot.bench:bench_explode", (), quick_skip="too slow")
    assert bench.run(slow, quick=True).reason == "--quick: too slow"


def _outcome(results: dict) -> bench.Outcome:
    figures = (
        bench.Figure("median", "median_us", "<= 60 us", 60.0, ratio="speedup", ratio_label="theirs / ours"),
        bench.Figure("mae", "mae_ours", "<= theirs", limit_key="mae_theirs"),
        bench.Figure("nested", "run/times_real_time"),
        bench.Figure("absent", "nowhere_us"),
    )
    return bench.Outcome(bench.Benchmark("demo", "Demo", "m:bench_demo", figures), "ok", 1.0, results=results)


def test_rows_say_whether_each_target_is_met():
    rows = _outcome(
        {
            "median_us": np.float64(75.0),
            "speedup": 2.0,
            "mae_ours": [1.0, 3.0],
            "mae_theirs": [1.5, 2.0],
            "run": {"times_real_time": 40.0},
        }
    ).rows()
    assert [r["meets"] for r in rows] == [False, False, None, None]  # 75 > 60; y of MAE 3 > 2
    assert rows[0]["ratio"] == 2.0 and rows[2]["value"] == 40.0 and rows[3]["value"] is None


def test_report_is_versioned_json_and_prints_misses_and_skips():
    ok = _outcome(
        {
            "median_us": np.float64(50.0),
            "speedup": 3.0,
            "mae_ours": np.array([1.0, 1.0]),
            "mae_theirs": [2.0, 2.0],
            "run": {"times_real_time": float("inf")},
        }
    )
    skipped = bench.Outcome(
        bench.Benchmark("fw", "Firmware", "m:bench_fw", ()), "skipped", reason="no simavr"
    )
    doc = json.loads(json.dumps(bench.report([ok, skipped], True, bench.machine(), bench.versions())))
    assert (doc["format"], doc["version"], doc["quick"]) == ("cellbot-bench", 1, True)
    assert doc["machine"]["cores"] >= 1 and "numpy" in doc["versions"] and doc["machine"]["thread_pools"]
    assert doc["benchmarks"][0]["figures"][0]["meets"] is True
    assert doc["benchmarks"][1] | {"wall_s": 0} == {
        "name": "fw",
        "title": "Firmware",
        "function": "m:bench_fw",
        "status": "skipped",
        "reason": "no simavr",
        "wall_s": 0,
        "figures": [],
        "results": {},
    }
    out = io.StringIO()
    bench.print_report(doc, Console(file=out, width=200))
    text = out.getvalue()
    assert "50.0 us" in text and "3.0x  theirs / ours" in text and "missing" in text
    assert "skipped: no simavr" in text and "cores" in text


def test_values_carry_the_unit_their_key_names():
    assert bench.format_value("p99_us", 1234.5) == "1,234 us"
    assert bench.format_value("fit_s", 2.345) == "2.35 s"
    assert bench.format_value("no_frames/times_real_time", 54.44) == "54.4x"
    assert bench.format_value("mae_xy", [1.2345, 2.0]) == "1.23, 2"


def test_cli_runs_a_benchmark_and_prints_json(capfd):
    assert main(["bench", "--quick", "--json", "--only", "rig_lockstep", "gp_fit"]) == 0
    doc = json.loads(capfd.readouterr().out)
    fit, rig = doc["benchmarks"]  # in the suite's order
    assert fit["status"] == "skipped" and fit["reason"].startswith("--quick: ")
    assert (rig["status"], rig["reason"]) == ("ok", "") and rig["results"]["realtime_factor"] > 0


def test_cli_refuses_an_unknown_benchmark_in_one_line(capfd):
    assert main(["bench", "--only", "nope"]) == 2
    assert (
        capfd.readouterr()
        .err.strip()
        .startswith("cellbot bench: error: unknown benchmark nope; the suite has: ")
    )


def test_cli_refuses_a_thread_count_below_one_in_one_line(capfd):
    with pytest.raises(SystemExit) as exit_:  # argparse's exit for a bad option
        main(["bench", "--blas-threads", "0"])
    err = capfd.readouterr().err.strip()
    assert exit_.value.code == 2 and err.startswith(
        "cellbot bench: error: argument --blas-threads: 0 is below 1"
    )
    assert len(err.splitlines()) == 1
