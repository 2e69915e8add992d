"""The feedback dataset (Parquet, one row per mark) loads back with pyarrow and pandas; the TensorBoard tarball
holds the run's event files only."""
from __future__ import annotations

import io
import json
import tarfile
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
from api_support import World

from iters.core.run_dir import RunDir

API = "/api/v1"


def test_the_feedback_dataset_loads_back_with_its_marks_steps_and_trajectories(art_world: World) -> None:
    w = art_world
    alice, bob = w.new_user("alice"), w.new_user("bob")
    run = w.create_run(headers=alice)
    url = f"{API}/runs/{run['id']}/export/dataset"
    empty = pq.read_table(io.BytesIO(w.client.get(url, headers=alice).content))
    assert empty.num_rows == 0 and "marked_states" in empty.column_names

    w.worker_summary(run["id"], 1, T=10)
    trajs = w.trajectories(run["id"], headers=alice)
    marks = [(trajs[1], 2, 4, {"kind": "action"}), (trajs[0], 0, 1, {"kind": "feature", "features": ["agent_x"]})]
    for t, start, end, expl in marks:
        r = w.client.post(f"{API}/runs/{run['id']}/iterations/1/marks", headers=alice,
                          json={"trajectory_id": t["id"], "start_step": start, "end_step": end, "explanation": expl})
        assert r.status_code == 201, r.text

    r = w.client.get(url, headers=alice)
    assert r.status_code == 200 and r.headers["content-type"] == "application/vnd.apache.parquet"
    assert r.headers["content-disposition"] == f'attachment; filename="run-{run["id"]}-feedback.parquet"'
    table = pq.read_table(io.BytesIO(r.content))
    names = json.loads(table.schema.metadata[b"iters.feature_names"])
    assert names == ["agent_x", "agent_y", "goal_x", "goal_y", "orient"]
    assert json.loads(table.schema.metadata[b"iters.params"])["env"] == "gridworld"
    df = pd.read_parquet(io.BytesIO(r.content))
    assert len(df) == 2 and list(df["iteration"]) == [1, 1]
    by_kind = {row.explanation_kind: row for row in df.itertuples()}
    act, feat = by_kind["action"], by_kind["feature"]
    assert (act.start_step, act.end_step, act.trajectory_id, act.trajectory_rank) == (2, 4, trajs[1]["id"], 1)
    assert list(feat.explanation_features) == ["agent_x"] and json.loads(feat.explanation) == marks[1][3]
    steps = trajs[1]["steps"]
    want_states = [[s["features"][n] for n in names] for s in steps] + [[trajs[1]["final"]["features"][n] for n in names]]
    assert [list(s) for s in act.trajectory_states] == want_states  # T+1 states, the final one included
    assert [list(s) for s in act.marked_states] == want_states[2:6]  # steps 2..4 and the state after step 4
    assert list(act.marked_actions) == [s["action"] for s in steps[2:5]]
    assert list(act.trajectory_actions) == [s["action"] for s in steps] and act.trajectory_length == 10
    assert list(act.marked_action_names) == [s["action_name"] for s in steps[2:5]]
    assert act.author == "alice" and act.status == "pending"
    assert w.client.get(url, headers=bob).status_code == 404


def test_the_tensorboard_tarball_has_the_runs_event_files_only(art_world: World, tmp_path: Path) -> None:
    w = art_world
    alice = w.new_user("alice")
    run = w.create_run(headers=alice)
    url = f"{API}/runs/{run['id']}/tensorboard"
    assert w.client.get(url, headers=alice).status_code == 404  # nothing written yet
    tb = RunDir.of(w.settings.artifacts_dir, run["id"]).root / "tensorboard"
    (tb / "dqn").mkdir(parents=True)
    (tb / "iters").mkdir()
    (tb / "dqn" / "events.out.tfevents.1").write_bytes(b"dqn events")
    (tb / "iters" / "events.out.tfevents.2").write_bytes(b"iters events")
    (tmp_path / "secret").write_bytes(b"secret")
    (tb / "iters" / "leak").symlink_to(tmp_path / "secret")
    r = w.client.get(url, headers=alice)
    assert r.status_code == 200 and r.headers["content-type"] == "application/gzip"
    with tarfile.open(fileobj=io.BytesIO(r.content), mode="r:gz") as tar:
        got = {m.name: tar.extractfile(m).read() for m in tar.getmembers() if m.isfile()}
    prefix = f"run-{run['id']}-tensorboard"
    assert got == {f"{prefix}/dqn/events.out.tfevents.1": b"dqn events",
                   f"{prefix}/iters/events.out.tfevents.2": b"iters events"}
    assert w.client.get(url, headers=w.new_user("bob")).status_code == 404
