"""`iters reproduce-report` regenerates the reproduction report from the committed results files: the
committed page and README table are what the files give, and the plots are drawn again from metrics.json."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

from iters.cli import main
from iters.core import reproduce_report as rr

ROOT = Path(__file__).resolve().parents[2]


def test_committed_report_is_up_to_date() -> None:
    assert main(["reproduce-report", "--check"]) == 0, "run `make report` (iters reproduce-report) and commit"


def test_report_from_the_results_files(tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    shutil.copy(ROOT / "README.md", readme)
    assert main(["reproduce-report", "--docs", str(tmp_path / "docs"), "--readme", str(readme)]) == 0
    page = (tmp_path / "docs" / "reproduction.md").read_text()
    assert page == (ROOT / "docs" / "reproduction.md").read_text()
    for env, name in rr.HEADLINE.items():
        png = tmp_path / "docs" / "reproduction" / f"{name}.png"
        assert png.stat().st_size > 10_000, png
        summary = json.loads((ROOT / "bench" / "results" / name / "summary.json").read_text())
        ours = next(v for k, v in summary.items() if k.startswith("ITERS"))
        row = next(line for line in readme.read_text().splitlines() if line.startswith(f"| {env} |"))
        assert f"{ours['true_return']:.2f}" in row and f"{ours['marks_mean']:.2f}" in row
        assert name in row and "--collect" not in row and "--workdir" not in row
    for d in (ROOT / "bench" / "results").glob("repro-*"):
        if (d / "summary.json").is_file():
            assert f"`{d.name}`" in page, f"{d.name} has no row in the report"


def test_command_keeps_what_reruns_the_result() -> None:
    meta = {"command": "iters reproduce --budget-scale 1.0 --collect --env inventory --jobs 1 --lmbda 0.5 "
                       "--out bench/results/x --quiet --seeds 0 1 2 --user default --workdir /tmp/repro/runs"}
    assert rr.command_of(meta) == "iters reproduce --env inventory --lmbda 0.5 --out bench/results/x --seeds 0 1 2"
    assert rr.command_of({"command": "iters reproduce --user summary --jobs 3"}) == \
        "iters reproduce --user summary --jobs 3"


def test_iters_reproduce_into_bench_results_regenerates_the_report(tmp_path, monkeypatch) -> None:
    """The report follows a results directory written under bench/results, and only there."""
    from iters.core import reproduce

    assert rr.regenerate_after in reproduce.RESULTS_WRITTEN
    calls = []
    monkeypatch.setattr(rr, "main", lambda args: calls.append(args.results))
    rr.regenerate_after(tmp_path / "repro-x")
    assert calls == []
    rr.regenerate_after(rr.RESULTS / "repro-x")
    assert calls == [str(rr.RESULTS)]
