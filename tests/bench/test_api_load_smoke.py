"""bench/api_load.py --quick with 1 and 2 API processes: both servers answer every request (200 for GET
trajectories, 201 for POST marks) and the result has each count's figures and the targets beside them."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[2] / "bench"


def test_api_load_quick_compares_one_and_two_processes(tmp_path: Path) -> None:
    out = tmp_path / "api_load_processes.json"
    done = subprocess.run([sys.executable, str(BENCH / "api_load.py"), "--quick", "--seconds", "0.5",
                           "--processes", "1", "2", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-4000:]
    d = json.loads(out.read_text())
    assert d["name"] == "api_load_processes" and d["budget"] == "smoke" and d["config"]["processes"] == [1, 2]
    for n in ("1", "2"):
        run = d["runs"][n]
        assert run["uvicorn_workers"] == int(n)
        assert set(run["phases"]) == {"get_trajectories/closed", "post_marks/closed"}
        assert run["phases"]["get_trajectories/closed"]["statuses"] == {
            "200": run["phases"]["get_trajectories/closed"]["requests"]}
        assert run["phases"]["post_marks/closed"]["statuses"] == {"201": run["phases"]["post_marks/closed"]["requests"]}
        assert run["phases"]["get_trajectories/closed"]["requests"] > 0
    assert len(d["targets"]) == 6 and all(t["met"] is None for t in d["targets"])  # a smoke judges nothing
    assert {r[0] for r in d["tables"][0]["rows"]} == {1, 2}
