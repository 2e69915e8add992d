"""Smoke tests of the benchmark suite: each bench's smallest configuration runs and writes
strict JSON with the fields the README generator reads; the generator keeps hand-written text."""
from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "bench"
sys.path.insert(0, str(BENCH))


def _strict(path: Path) -> dict:
    def no_const(x: str) -> None:
        raise AssertionError(f"{path.name} is not strict JSON: {x}")
    d = json.loads(path.read_text(), parse_constant=no_const)
    assert isinstance(d, dict)
    return d


def _standalone_smoke(name: str, tmp_path: Path) -> dict:
    """Run ``bench/<name>.py --budget smoke`` in its own process; its checked result."""
    import subprocess

    subprocess.run([sys.executable, str(BENCH / f"{name}.py"), "--budget", "smoke", "--out", str(tmp_path)],
                   check=True, timeout=600)
    d = _strict(tmp_path / f"{name}.json")
    _check(d, name)
    return d


def _check(d: dict, name: str) -> None:
    assert d["name"] == name
    assert d["budget"] == "smoke"
    assert d["machine"]["nproc"] and d["machine"]["date"]
    assert d["seconds"] > 0
    for t in d["tables"]:
        assert t["rows"], t["title"]
        assert all(len(r) == len(t["columns"]) for r in t["rows"]), t["title"]
    for t in d.get("targets", []):
        assert {"item", "target", "measured", "met"} <= set(t)


@pytest.mark.parametrize("name", ["feedback_scaling", "iteration_overhead", "human_effort", "highway_sampling"])
def test_bench_smoke_writes_json(name: str, tmp_path: Path) -> None:
    mod = importlib.import_module(name)
    kwargs = {"cache": tmp_path / "cache"} if name == "human_effort" else {}
    mod.run("smoke", tmp_path, **kwargs)
    d = _strict(tmp_path / f"{name}.json")
    _check(d, name)
    if name == "feedback_scaling":
        assert all(r["counts_equal"] for r in d["reference_p"] + d["reference_b"])
        assert d["exponents"]["B"]["buffer"] == d["exponents"]["B"]["buffer"]  # not NaN / None
    if name == "iteration_overhead":
        row = d["envs"]["gridworld"]["rows"][0]
        assert row["ratio"] > 0 and row["feedback_s"] > 0 and row["store_s"] > 0
    if name == "highway_sampling":
        assert d["ratio_2proc"]["median"] > 0
    if name == "human_effort":
        assert d["envs"]["gridworld"]["iterations_run"] >= 1


def test_turnaround_bench_drives_a_real_app(tmp_path: Path) -> None:
    """bench/turnaround.py against a real API + worker (run_local.py --temp): a submit with a mark is timed
    until the next iteration trains, beside a plain chunk."""
    import subprocess

    subprocess.run([sys.executable, str(BENCH / "turnaround.py"), "--budget", "smoke", "--envs", "inventory",
                    "--k", "300", "--out", str(tmp_path)], check=True, timeout=600)
    d = _strict(tmp_path / "turnaround.json")
    _check(d, "turnaround")
    row = d["envs"]["inventory"]["rows"][0]
    assert row["marks"] >= 1 and row["fit_epochs"] >= 1
    assert 0 < row["submit_to_training_s"] < row["iteration_s"] and row["plain_chunk_s"] > 0
    assert row["plain_cpu_s"] > 0 and row["cpu_ratio"] > 0  # the worker's recorded CPU seconds reached the bench
    assert "in CPU time" in d["targets"][1]["note"]
    assert "k = 300 (default 10,000)" in d["targets"][0]["item"]
    assert d["config"]["plain"] == "concurrent"  # the plain chunk ran beside the worker's


def test_a_recorded_command_leaves_out_where_the_result_went() -> None:
    from report import bench_command

    argv = ["--budget", "reduced", "--out", "/tmp/x", "--k", "1200", "--note=said", "--out=/tmp/y", "--note", "n"]
    assert bench_command("bench/vec_env_chunk.py", argv) == "python bench/vec_env_chunk.py --budget reduced --k 1200"
    assert bench_command("bench/turnaround.py", []) == "python bench/turnaround.py"


def test_report_keeps_hand_written_sections(tmp_path: Path) -> None:
    report = importlib.import_module("report")
    res = tmp_path / "results"
    report.write_result("demo", {"title": "Demo", "budget": "smoke", "seconds": 1.0, "value": float("nan"),
                                 "tables": [{"title": "t", "columns": ["a", "b"], "rows": [[1, {"median": 2.0, "n": 1}]]}],
                                 "targets": [{"item": "x", "target": "≤ 1", "measured": 0.5, "met": True}]}, res)
    assert _strict(res / "demo.json")["value"] is None
    readme = tmp_path / "README.md"
    readme.write_text("# Bench\n\nhand-written intro\n\n" + report.START + "\nold\n" + report.END + "\n\n## Hand-written notes\nkeep me\n")
    report.update_readme(res, readme)
    text = readme.read_text()
    assert "hand-written intro" in text and "keep me" in text and "old" not in text
    assert "### Demo" in text and "| x | ≤ 1 | 0.5 | yes |" in text
    report.update_readme(res, readme)  # idempotent
    assert readme.read_text() == text


def test_run_all_reports_missing_and_unknown(tmp_path: Path) -> None:
    run_all = importlib.import_module("run_all")
    rc = run_all.main(["--budget", "smoke", "--out", str(tmp_path), "--only", "nothing_by_this_name"])
    assert rc == 0
    rec = _strict(tmp_path / "_run_all.json")
    assert rec["finished"] and rec["steps"] == []
    assert "# Benchmark results" in (tmp_path / "RESULTS.md").read_text()


def test_human_effort_from_a_reproduction(tmp_path: Path) -> None:
    """Match figures from recorded `iters reproduce` rows: the first iteration within 10 % of M_true's goal
    rate and the marks given until then, per seed."""
    import human_effort

    res_dir = tmp_path / "repro-gridworld-x"
    res_dir.mkdir()
    rows = [{"method": m, "seed": 0, "iteration": 1, "goal": g, "true_return": r, "total_marks": 0}
            for m, g, r in (("M_true", 1.0, -5.4), ("M_env", 0.0, -51.0))]
    rows += [{"method": "ITERS", "seed": 0, "iteration": i, "goal": g, "true_return": -50 + 10 * i, "total_marks": t}
             for i, g, t in ((1, 0.0, 1), (2, 0.95, 2), (3, 0.5, 3), (4, 0.92, 3), (5, 1.0, 3))]
    (res_dir / "metrics.json").write_text(json.dumps(rows))
    (res_dir / "summary.json").write_text(json.dumps({"meta": {"k": 100}}))
    human_effort.write_from_reproductions([str(res_dir)], tmp_path, "t")
    d = _strict(tmp_path / "human_effort_t.json")
    seed = d["envs"]["gridworld"]["seeds"]["0"]
    assert (seed["match_iteration"], seed["marks_to_match"], seed["stable_from_iteration"]) == (2, 2, 4)
    assert seed["total_marks"] == 3 and d["tables"][0]["rows"][0][3] == "0"


@pytest.mark.parametrize("script", sorted(p.name for p in (BENCH / "studies").glob("*.py")))
def test_study_scripts_start(script: str) -> None:
    """The study scripts live outside the suite; each still imports what it needs and parses its options."""
    import subprocess

    p = subprocess.run([sys.executable, str(BENCH / "studies" / script), "--help"], capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "usage:" in p.stdout


def test_results_page_is_up_to_date() -> None:
    results_page = importlib.import_module("results_page")
    assert results_page.main(["--check"]) == 0, "run `python bench/results_page.py` and commit docs/benchmarks/results.md"


def test_denormals_bench_counts_the_optimizer_state_and_times_both_arms(tmp_path: Path) -> None:
    d = _standalone_smoke("denormals", tmp_path)
    assert 0 <= d["denormal_share"] < 1 and d["optimizer_step"] > 0
    (row,) = d["tables"][0]["rows"]
    assert row[1] > 0 and row[2] > 0 and row[3] == pytest.approx(row[1] / row[2])


def test_highway_fast_paths_bench_times_both_arms(tmp_path: Path) -> None:
    d = _standalone_smoke("highway_fast_paths", tmp_path)
    env_row, chunk_row = d["tables"][0]["rows"]
    for row in (env_row, chunk_row):
        assert row[1]["median"] > 0 and row[2]["median"] > 0 and row[3]["median"] > 0


def test_unroll_processes_bench_times_both_arms(tmp_path: Path) -> None:
    d = _standalone_smoke("unroll_processes", tmp_path)
    one, two = d["tables"][0]["rows"]
    assert (one[0], two[0]) == (1, 2) and one[2] == two[2] > 0  # the same episodes in both arms
    assert one[1]["median"] > 0 and two[1]["median"] > 0 and two[4]["median"] > 0


@pytest.mark.redis
def test_fault_recovery_bench_injects_every_fault(tmp_path: Path) -> None:
    """bench/fault_recovery.py --budget smoke (the tests' timings, fake core): each fault is injected on a
    real API and worker, recovered from, and its run ends done with no mark lost and no phase done twice."""
    import os
    import shutil
    import subprocess

    pg_bin = Path(os.environ.get("ITERS_TEST_PG_BIN", "/usr/lib/postgresql/15/bin"))
    if shutil.which("redis-server") is None or not (pg_bin / "initdb").is_file():
        pytest.skip("needs redis-server and PostgreSQL's programs (ITERS_TEST_PG_BIN)")
    subprocess.run([sys.executable, str(BENCH / "fault_recovery.py"), "--budget", "smoke", "--out",
                    str(tmp_path)], check=True, timeout=600)
    d = _strict(tmp_path / "fault_recovery.json")
    _check(d, "fault_recovery")
    faults = d["faults"]
    assert set(faults) == {"worker_kill", "pool_child_kill", "redis", "postgres"}
    for name, r in faults.items():
        assert "error" not in r, (name, r)
        assert 0 < r["recovery_s"] < 60 and r["run_status"] == "done", (name, r)
        assert r["marks_lost"] == 0 and r["phases_done_twice"] == 0, (name, r)
    assert faults["postgres"]["api_status_while_down"] == 503
    assert all(t["met"] is None for t in d["targets"])  # a smoke judges nothing
