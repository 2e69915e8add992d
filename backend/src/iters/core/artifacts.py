"""The files of a run a person can take home, by name: where each lives in the run directory.

Torch-free (the API serves these files): names, their place in :class:`~iters.core.run_dir.RunDir` and
the R_s manifest that the loop writes beside ``rs.pt``.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from iters.core.run_dir import RunDir

__all__ = ["IterationArtifact", "ITERATION_ARTIFACTS", "MANIFEST_FORMAT", "TENSORBOARD_DIR", "iteration_artifact_path",
           "reward_model_manifest"]

MANIFEST_FORMAT = "iters.reward_model/1"
#: TensorBoard event files of the run, under its directory (written by iters.core.run_tensorboard)
TENSORBOARD_DIR = "tensorboard"


@dataclass(frozen=True)
class IterationArtifact:
    """One downloadable file of iteration i: ``locate(run_dir, i)`` is where the worker writes it."""

    name: str
    locate: Callable[[RunDir, int], Path]
    media_type: str
    description: str


ITERATION_ARTIFACTS: dict[str, IterationArtifact] = {a.name: a for a in (
    IterationArtifact("model.zip", lambda rd, i: rd.checkpoint(i) / "model.zip", "application/zip",
                      "the DQN agent after chunk i (stable_baselines3.DQN.load)"),
    IterationArtifact("reward_model.pt", lambda rd, i: rd.feedback(i) / "rs.pt", "application/octet-stream",
                      "R_s after iteration i's feedback (RewardModel.load, or torch.load: state dict under 'net')"),
    IterationArtifact("reward_model.json", lambda rd, i: rd.feedback(i) / "rs.json", "application/json",
                      "the window layout R_s expects (features, bounds, actions, slices, network)"),
    IterationArtifact("feedback_buffer.npz", lambda rd, i: rd.feedback(i) / "buffer.npz", "application/octet-stream",
                      "B and M after iteration i's feedback (numpy.load: windows, counts)"),
)}

#: R_s is fitted only by an iteration with marks: the one in force after iteration i is the latest j ≤ i.
CARRIED_FORWARD = ("reward_model.pt", "reward_model.json")


def iteration_artifact_path(rd: RunDir, iteration: int, name: str) -> Path | None:
    """Where the artifact ``name`` of ``iteration`` lives in ``rd`` (None: not an artifact name).

    Only names of :data:`ITERATION_ARTIFACTS` map to a path; the iteration is an int, so nothing a
    request sends can point outside the run directory. R_s (:data:`CARRIED_FORWARD`) is the one in force
    after ``iteration``: fitted by it or, when it had no marks, by the latest earlier iteration that had.
    """
    art = ITERATION_ARTIFACTS.get(name)
    if art is None:
        return None
    if name in CARRIED_FORWARD:
        for j in range(int(iteration), 0, -1):
            if (found := art.locate(rd, j)).is_file():
                return found
    return art.locate(rd, int(iteration))


def reward_model_manifest(task: Any, l: int, *, lmbda: float, scaled: bool, rs_fit: str) -> dict[str, Any]:
    """What a program outside ITERS needs to feed R_s: the window layout, bounds and the network.

    ``task`` is a :class:`~iters.core.spec.TaskSpec`. Layout of a window of a segment of L ≤ l steps:
    ``[s_0 … s_{L-1}, s_L, random states × (l-L) | a_0 … a_{L-1}, random actions × (l-L) | L]``.
    """
    d = len(task.features)
    n_states = (l + 1) * d
    size = n_states + l + 1
    return {
        "format": MANIFEST_FORMAT,
        "env": task.name,
        "l": int(l),
        "d": d,
        "input_size": size,
        "lmbda": float(lmbda),
        "rs_fit": rs_fit,
        "features": [{"name": f.name, "low": float(f.low), "high": float(f.high), "kind": f.kind}
                     for f in task.features],
        "actions": list(task.actions),
        "layout": {
            "states": {"start": 0, "stop": n_states, "shape": [l + 1, d],
                       "order": "row-major: l+1 steps of d features; the L+1 real states first (the last is the "
                                "state after the segment), then random padding within the feature bounds"},
            "actions": {"start": n_states, "stop": n_states + l,
                        "order": "the L actions of the segment (ids), then random action ids"},
            "length": {"index": size - 1, "meaning": "L, the number of real steps (1..l)"},
        },
        "network": {
            "layers": [[size, 128], [128, 512], [512, 128], [128, 1]],
            "activation": "relu",
            "input_scaling": scaled,
            "state_dict_key": "net",
            "note": "torch.nn.Sequential of Linear/ReLU; with input_scaling the first module is a fixed "
                    "(x - low) * inv_span map whose buffers are in the state dict",
        },
        "target": "R_s(window) ≈ -M: minus how often windows like it were marked",
        "shaping": "reward_t = R_env + lmbda * sum over L = 1..min(l, t+1) of R_s(window of the last L steps)",
    }
