"""Taking the agent home, end to end: a real worker trains a GridWorld run, the real API (uvicorn) lists and
streams its artifacts, and the snippets of docs/artifacts.md download the agent, play an episode with it and
score windows with the downloaded R_s; the run's TensorBoard tarball and feedback dataset load back."""
from __future__ import annotations

import ast
import io
import re
import subprocess
import sys
import tarfile
from pathlib import Path

import httpx
import pandas as pd
import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from iters.client.rest import ItersClient

from .harness import ROOT, ApiServer, Worker, flush_redis_db, wait_until, worker_env

REDIS = "redis://127.0.0.1:6379/11"
pytestmark = [pytest.mark.redis, pytest.mark.slow]
SMALL = {"k": 200, "n": 1, "m": 2, "l": 4, "p": 50, "lmbda": 0.1, "seed": 3, "b0_episodes": 3,
         "eval_episodes": 2, "summary_episodes": 3,
         "dqn": {"policy_kwargs": {"net_arch": [16, 16]}, "learning_starts": 50, "buffer_size": 1000}}


def doc_snippets() -> list[str]:
    """The python blocks of docs/artifacts.md's section "Load the agent and run it", in order."""
    text = (ROOT / "docs" / "artifacts.md").read_text().split("## Load the agent and run it", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_download_the_agent_and_run_it_as_the_docs_say(store, tmp_path: Path) -> None:
    db_url, _ = store
    art = tmp_path / "artifacts"
    flush_redis_db(REDIS)
    api = ApiServer(db_url, REDIS, art)
    w = Worker(worker_env(db_url, REDIS, art), "wa", tmp_path)
    try:
        with ItersClient(api.url) as c:
            rid = c.create_run("gridworld", auto=True, rs_scale_inputs=True, **SMALL)["id"]
            wait_until(lambda: c.run(rid)["status"] in ("done", "failed"), 240, "the run to finish", workers=[w])
            assert c.run(rid)["status"] == "done", w.log()[-3000:]
            assert c.iterations(rid)[0]["metrics"]["feedback"]["marks"] >= 1  # R_s was fitted
            listed = {a["name"]: a for a in c.request("GET", f"/runs/{rid}/iterations/1/artifacts")["items"]}
        assert set(listed) == {"model.zip", "reward_model.pt", "reward_model.json", "feedback_buffer.npz"}
        rd = art / f"run_{rid}"
        assert listed["model.zip"]["size"] == (rd / "ckpt/iter_1/model.zip").stat().st_size > 0
        manifest = httpx.get(f"{api.url}/api/v1/runs/{rid}/iterations/1/artifacts/reward_model.json").json()
        assert manifest["env"] == "gridworld" and manifest["l"] == 4
        assert manifest["input_size"] == 5 * manifest["d"] + 4 + 1 and manifest["network"]["input_scaling"] is True

        work = tmp_path / "home"
        work.mkdir()
        snippet = "\n".join(doc_snippets()).replace(
            'api, run, iteration, env_name = "http://127.0.0.1:8000/api/v1", 1, 1, "gridworld"',
            f'api, run, iteration, env_name = "{api.url}/api/v1", {rid}, 1, "gridworld"')
        assert f'/api/v1", {rid}, 1, "gridworld"' in snippet  # the docs' settings line was found and replaced
        out = subprocess.run([sys.executable, "-c", snippet], cwd=work, capture_output=True, text=True, timeout=180)
        assert out.returncode == 0, out.stdout + out.stderr
        assert re.search(r"episode return -?\d+\.\d\d", out.stdout), out.stdout
        scores = ast.literal_eval(re.search(r"^R_s (\[.*\])$", out.stdout, flags=re.M).group(1))
        assert len(scores) == 4 and all(isinstance(v, float) for v in scores)
        assert (work / "model.zip").read_bytes() == (rd / "ckpt/iter_1/model.zip").read_bytes()

        tb = httpx.get(f"{api.url}/api/v1/runs/{rid}/tensorboard")
        assert tb.status_code == 200
        with tarfile.open(fileobj=io.BytesIO(tb.content), mode="r:gz") as tar:
            tar.extractall(tmp_path / "tb", filter="data")
        logs = tmp_path / "tb" / f"run-{rid}-tensorboard"
        for sub, tags in (("dqn", {"train/loss"}), ("iters", {"eval/env_return", "feedback/marks", "rs/val_loss"})):
            acc = EventAccumulator(str(logs / sub))
            acc.Reload()
            assert tags <= set(acc.Tags()["scalars"]), (sub, acc.Tags())

        data = httpx.get(f"{api.url}/api/v1/runs/{rid}/export/dataset")
        df = pd.read_parquet(io.BytesIO(data.content))
        with ItersClient(api.url) as c:
            marks = c.marks(rid, 1)
        assert list(df["mark_id"]) == [m["id"] for m in marks] and set(df["explanation_kind"]) == {"action"}
        assert all(len(s) == e - b + 2 for s, b, e in zip(df["marked_states"], df["start_step"], df["end_step"]))
    finally:
        w.stop()
        api.stop()
