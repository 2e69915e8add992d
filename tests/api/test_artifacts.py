"""Artifacts over REST: listing with sizes, streamed downloads, the allow-list, path checks and owners.

The files are written here as the worker lays them out (``core.artifacts``); the worker writing real
ones, and the downloaded agent stepping its env, is tests/worker/test_integration_artifacts.py.
"""
from __future__ import annotations

import os
from pathlib import Path

from api_support import World

from iters.core.run_dir import RunDir

API = "/api/v1"


def _write(path: Path, data: bytes) -> bytes:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return data


def test_list_and_download_what_the_worker_wrote(art_world: World) -> None:
    w = art_world
    alice = w.new_user("alice")
    run = w.create_run(headers=alice)
    w.worker_summary(run["id"], 1)
    w.worker_summary(run["id"], 2)
    base = f"{API}/runs/{run['id']}/iterations"
    assert w.client.get(f"{base}/1/artifacts", headers=alice).json() == {"items": []}
    rd = RunDir.of(w.settings.artifacts_dir, run["id"]).root
    model = _write(rd / "ckpt/iter_1/model.zip", os.urandom(3 * (1 << 20) + 17))  # several stream chunks
    rs = _write(rd / "feedback/iter_1/rs.pt", b"weights-1")
    _write(rd / "feedback/iter_1/rs.json", b'{"format": "iters.reward_model/1"}')
    buf = _write(rd / "feedback/iter_1/buffer.npz", b"npz")
    _write(rd / "ckpt/iter_2/model.zip", b"model-2")

    items = {a["name"]: a for a in w.client.get(f"{base}/1/artifacts", headers=alice).json()["items"]}
    assert set(items) == {"model.zip", "reward_model.pt", "reward_model.json", "feedback_buffer.npz"}
    assert items["model.zip"]["size"] == len(model) and items["feedback_buffer.npz"]["size"] == len(buf)
    assert items["model.zip"]["media_type"] == "application/zip"
    r = w.client.get(f"{base}/1/artifacts/model.zip", headers=alice)
    assert r.status_code == 200 and r.content == model
    assert r.headers["content-length"] == str(len(model))
    assert r.headers["content-disposition"] == f'attachment; filename="run-{run["id"]}-iteration-1-model.zip"'

    # iteration 2 had no marks: its R_s is iteration 1's; its buffer does not exist
    items2 = {a["name"]: a for a in w.client.get(f"{base}/2/artifacts", headers=alice).json()["items"]}
    assert set(items2) == {"model.zip", "reward_model.pt", "reward_model.json"}
    assert items2["reward_model.pt"]["source_iteration"] == 1 and items2["model.zip"]["source_iteration"] == 2
    assert w.client.get(f"{base}/2/artifacts/reward_model.pt", headers=alice).content == rs
    assert w.client.get(f"{base}/2/artifacts/model.zip", headers=alice).content == b"model-2"


def test_unknown_missing_and_escaping_names_are_the_same_404(art_world: World, tmp_path: Path) -> None:
    w = art_world
    alice = w.new_user("alice")
    run = w.create_run(headers=alice)
    w.worker_summary(run["id"], 1)
    rd = RunDir.of(w.settings.artifacts_dir, run["id"]).root
    _write(rd / "config.json", b"{}")
    secret = _write(tmp_path / "outside.txt", b"secret")
    (rd / "ckpt/iter_1").mkdir(parents=True)
    (rd / "ckpt/iter_1/model.zip").symlink_to(tmp_path / "outside.txt")  # points outside the artifacts
    base = f"{API}/runs/{run['id']}/iterations/1/artifacts"
    for name in ("model.zip", "feedback_buffer.npz", "config.json", "...", "rs.pt", "%2e%2e%2fconfig.json",
                 "..%2F..%2Fconfig.json", "x" * 64):
        r = w.client.get(f"{base}/{name}", headers=alice)
        assert r.status_code == 404, (name, r.status_code, r.text)
        assert secret not in r.content
        body = r.json()
        # a name with an encoded slash matches no route at all: the router's own 404
        assert body["code"] == "not_found" and (body["detail"].endswith(f"of iteration 1 of run {run['id']} not found")
                                                or body["detail"] == "Not Found"), (name, body)
    details = {w.client.get(f"{base}/{n}", headers=alice).json()["detail"].replace(repr(n), "NAME")
               for n in ("model.zip", "feedback_buffer.npz", "config.json", "nothing.bin")}
    assert details == {f"artifact NAME of iteration 1 of run {run['id']} not found"}
    assert w.client.get(base, headers=alice).json() == {"items": []}  # the escaping symlink is not listed
    assert w.client.get(f"{API}/runs/{run['id']}/iterations/7/artifacts", headers=alice).status_code == 404


def test_another_users_artifacts_are_404_and_a_token_is_needed(art_world: World) -> None:
    w = art_world
    alice, bob = w.new_user("alice"), w.new_user("bob")
    run = w.create_run(headers=alice)
    w.worker_summary(run["id"], 1)
    _write(RunDir.of(w.settings.artifacts_dir, run["id"]).root / "ckpt/iter_1/model.zip", b"alice's agent")
    base = f"{API}/runs/{run['id']}/iterations/1/artifacts"
    for url in (base, f"{base}/model.zip"):
        assert w.client.get(url, headers=bob).status_code == 404
        assert w.client.get(url).status_code == 401
    assert w.client.get(f"{base}/model.zip", headers=alice).content == b"alice's agent"
