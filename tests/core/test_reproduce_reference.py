"""The published reference figures load for every environment, whatever their CSVs call the columns."""
from __future__ import annotations

import pytest

pytest.importorskip("pandas")

from iters.core import reproduce  # noqa: E402


@pytest.mark.parametrize("env", ["gridworld", "inventory", "highway"])
def test_reference_summary_reads_each_env(env: str) -> None:
    if not (reproduce.shared_dir() / "reference" / "original-eval" / env).exists():
        pytest.skip("../shared/reference is not beside this checkout")
    summary = reproduce.reference_summary(env)
    assert "IRS" in summary and "M_env" in summary
    if env == "highway":
        assert summary["M_env"]["lane_changes_per_window"] == pytest.approx(1.49)
    if env == "gridworld":
        assert summary["M_env"]["true_return"] == pytest.approx(-51.0)
        assert summary["IRS"]["λ=0.1"]["marks_per_seed"] == pytest.approx(3.0)
