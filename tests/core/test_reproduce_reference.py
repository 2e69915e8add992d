"""The published reference figures load for every environment, whatever their CSVs call the columns."""
from __future__ import annotations

import pytest

from iters.core import reproduce


@pytest.mark.parametrize("env", ["gridworld", "inventory", "highway"])
def test_reference_summary_reads_each_env(env: str) -> None:
    assert (reproduce.reference_dir() / env / "best_summary_expl" / "IRS.csv").exists()  # in the repository
    summary = reproduce.reference_summary(env)
    assert {"IRS", "M_env", "M_true"} <= set(summary)  # Highway's M_true file is ``expert`` (no suffix)
    if env == "highway":
        assert summary["M_env"]["lane_changes_per_window"] == pytest.approx(1.49)
        assert summary["M_true"]["lane_changes_per_window"] == pytest.approx(2.17)  # its iteration 21
        assert summary["M_true"]["true_return"] == pytest.approx(24.02, abs=0.01)
    if env == "gridworld":
        assert summary["M_env"]["true_return"] == pytest.approx(-51.0)
        assert summary["IRS"]["λ=0.1"]["marks_per_seed"] == pytest.approx(3.0)


def _rows(metric: str | None) -> list[dict]:
    rows = []
    for method, lmbda in (("ITERS", 2.0), ("M_env", None), ("M_true", None)):
        for seed in (0, 1):
            for it in (1, 2, 3):
                r = {"method": method, "lmbda": lmbda, "seed": seed, "iteration": it, "true_return": it + seed}
                if metric:
                    r[metric] = 1.0 / it
                rows.append(r)
    return rows


@pytest.mark.parametrize(("env", "metric", "panels"), [("highway", "lane_changes_per_window", 2),
                                                       ("gridworld", "goal", 2), ("highway", None, 1)])
def test_convergence_plot_adds_a_panel_for_the_task_metric(tmp_path, env: str, metric: str | None,
                                                           panels: int) -> None:
    """Beside the true reward, the plot shows the task's own metric when the rows carry it."""
    import matplotlib.image

    path = tmp_path / "convergence.png"
    reproduce.plot(_rows(metric), path, env, {"k": 10, "n": 3, "lambdas": [2.0]})
    height, width = matplotlib.image.imread(path).shape[:2]
    assert round(width / height / (8 / 5)) == panels  # each panel is 8 × 5 inches


def test_collect_over_empty_run_directories_says_what_to_do(tmp_path, capsys) -> None:
    from iters.cli import build_parser

    args = build_parser().parse_args(["reproduce", "--env", "inventory", "--collect", "--seeds", "0",
                                      "--no-baselines", "--workdir", str(tmp_path / "runs"),
                                      "--out", str(tmp_path / "out")])
    assert reproduce.main(args) == 2
    assert "no finished iteration" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
