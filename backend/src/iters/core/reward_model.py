"""R_s: the reward-shaping model of paper §3.3 (an MLP predicting -M, the user's mark count).

Architecture and training follow the reference: size→128→512→128→1 (ReLU), RMSprop lr 1e-3, MSE,
20 epochs, batch 512, 80/20 train/validation split. ``fit`` continues from the current weights
(``R_s = update(R_s, B, M)`` of Algorithm 1), either over all of B each epoch (the reference) or, given
the rows that changed, over those plus a rehearsal sample of the rest (``fit_incremental``).
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from threadpoolctl import threadpool_limits
from torch import nn

from .atomic import atomic_path
from .cpus import usable_cpus

__all__ = ["RewardModel", "RefitPlan", "FIT_MODES", "configure_torch_threads", "refit_threads", "new_reward_model",
           "buffer_arrays"]

#: R_s optimizers: the reference's RMSprop, or Adam (the incremental refit's: it converges in far fewer rows).
OPTIMIZERS: dict[str, Callable[..., torch.optim.Optimizer]] = {"rmsprop": torch.optim.RMSprop,
                                                              "adam": torch.optim.Adam}

#: "incremental": changed rows + rehearsal until validation stalls (default); "full": the reference's
#: 20 epochs over all of B.
FIT_MODES = ("incremental", "full")


#: ``on_epoch(epochs done, most epochs)``: progress of a fit
EpochFn = Callable[[int, int], Any]


@dataclass(frozen=True)
class RefitPlan:
    """How much an incremental refit trains (see :meth:`RewardModel.fit_incremental`)."""

    rows_per_epoch: int = 16384  # changed rows per epoch
    rehearsal: float = 1.0  # unchanged rows per epoch, relative to the changed ones
    min_rehearsal: int = 4096
    max_epochs: int = 20
    patience: int = 2
    min_improvement: float = 0.02
    target_loss: float = 0.01  # stop once the validation MSE is this low (R_s within ~0.1 of -M)
    plateau_lr_factor: float = 0.5  # the learning rate shrinks by this after an epoch without improvement
    val_rows: int = 4096  # validation rows held out of each part, at most


def configure_torch_threads(n: int | None = None) -> int:
    """Set the compute threads of this process to ``n`` (default 1, or $ITERS_TORCH_THREADS): torch's
    intra-op threads and numpy's BLAS threads alike; and flush denormal floats to zero.

    Both pools spin-wait: on a busy core a second thread costs far more than it gives, and for a forward
    of a few rows (the wrapper's per-step R_s) handing the work to BLAS threads costs more than the work.
    The refit raises torch's count to the idle cores for its duration (:func:`refit_threads`).

    Adam's moments of weights whose gradient is (nearly) always zero decay into the denormal range, where
    x86 arithmetic is several times slower: 40 % of a GridWorld DQN's moment elements after 60,000 steps,
    and its chunks then cost 4–28 % more CPU (median 8.5 %, ``bench/results/denormals.json``). Flushed to zero, those values change
    no update measurably.
    """
    torch.set_flush_denormal(True)
    if n is None:
        n = int(os.environ.get("ITERS_TORCH_THREADS", "1"))
    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    _limit_blas_threads(n)
    return n


_blas_threads: int | None = None


def _limit_blas_threads(n: int) -> None:
    global _blas_threads
    if _blas_threads != n:
        threadpool_limits(limits=n, user_api="blas")
        _blas_threads = n


IDLE_SAMPLE_S = 0.1


def _idle_cpus(sample_s: float = IDLE_SAMPLE_S) -> float | None:
    """CPUs idle over the last ``sample_s`` seconds (Linux /proc/stat), or None where that cannot be read."""
    def read() -> tuple[int, int]:
        fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
        return fields[3] + (fields[4] if len(fields) > 4 else 0), sum(fields)  # idle + iowait, total

    try:
        idle0, total0 = read()
        time.sleep(sample_s)
        idle1, total1 = read()
    except (OSError, ValueError, IndexError):
        return None
    cpus = os.cpu_count() or 1
    return cpus * (idle1 - idle0) / max(1, total1 - total0)


def refit_threads(requested: int | None = None) -> int:
    """Torch threads for an R_s refit: ``requested``, or as many CPUs as this process may use and that
    were idle just before the fit (sampled for 0.1 s; at least 1).

    The fit's result does not depend on the thread count (tests/core/test_reward_model.py), only its
    speed: two threads are faster on an idle second core but much slower than one when they spin against a
    busy one, hence the check right before the fit rather than the lagging 1-minute load.
    """
    if requested is not None:
        return max(1, int(requested))
    cpus = usable_cpus()
    idle = _idle_cpus()
    if idle is None:
        idle = cpus - os.getloadavg()[0]
    return max(1, min(cpus, int(idle + 0.1)))  # a core counts when ≥ 90 % of it is idle


def new_reward_model(input_size: int, mode: str, seed: int = 0,
                     input_bounds: tuple[np.ndarray, np.ndarray] | None = None) -> "RewardModel":
    """A fresh R_s for a run's refit mode: the reference's RMSprop (lr 1e-3) for ``"full"``, Adam
    (lr 3e-3) for ``"incremental"``, whose refits stop after a few epochs."""
    if mode not in FIT_MODES:
        raise ValueError(f"rs_fit must be one of {', '.join(FIT_MODES)}, not {mode!r}")
    if mode == "full":
        return RewardModel(input_size, seed=seed, input_bounds=input_bounds)
    return RewardModel(input_size, seed=seed, lr=3e-3, optimizer="adam", input_bounds=input_bounds)


def buffer_arrays(buffer: Any) -> tuple[np.ndarray, np.ndarray]:
    """(windows (N,size) float32, counts M (N,)) of a FeedbackBuffer (or any object with those)."""
    windows = getattr(buffer, "windows")
    counts = getattr(buffer, "counts", None)
    if counts is None:
        counts = getattr(buffer, "M")
    return np.asarray(windows, dtype=np.float32), np.asarray(counts, dtype=np.float32)


class InputScale(nn.Module):
    """Fixed (not trained) affine map of each window element from [low, high] to [0, 1]."""

    def __init__(self, low: np.ndarray, high: np.ndarray) -> None:
        super().__init__()
        low = np.asarray(low, dtype=np.float32)
        span = np.asarray(high, dtype=np.float32) - low
        self.register_buffer("low", torch.from_numpy(low.copy()))
        self.register_buffer("inv_span", torch.from_numpy(np.where(span > 0, 1.0 / np.maximum(span, 1e-12), 1.0)
                                                          .astype(np.float32)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.low) * self.inv_span


class RewardModel:
    """Torch MLP R_s with ``fit(buffer)``, ``predict(windows)`` and atomic ``save``/``load``.

    ``input_bounds`` (per-element low/high, e.g. ``WindowCodec.bounds()``) puts a fixed [0, 1] scaling in
    front of the MLP; the reference feeds raw values (stock 0–50 next to actions 0–4 and L 1–7).
    """

    def __init__(self, input_size: int, seed: int = 0, epochs: int = 20, batch_size: int = 512,
                 lr: float = 1e-3, val_fraction: float = 0.2,
                 input_bounds: tuple[np.ndarray, np.ndarray] | None = None, optimizer: str = "rmsprop") -> None:
        if optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer must be one of {', '.join(OPTIMIZERS)}, not {optimizer!r}")
        self.input_size = int(input_size)
        self.seed = int(seed)
        self.epochs = epochs
        self.batch_size = batch_size
        self.lr = lr
        self.val_fraction = val_fraction
        gen_state = torch.random.get_rng_state()
        torch.manual_seed(self.seed)
        self.net = nn.Sequential(
            nn.Linear(self.input_size, 128), nn.ReLU(),
            nn.Linear(128, 512), nn.ReLU(),
            nn.Linear(512, 128), nn.ReLU(),
            nn.Linear(128, 1),
        )
        torch.random.set_rng_state(gen_state)  # do not disturb the caller's global torch RNG
        self.scaled = input_bounds is not None
        if input_bounds is not None:
            low, high = input_bounds
            if np.shape(low) != (self.input_size,) or np.shape(high) != (self.input_size,):
                raise ValueError(f"input_bounds must be two arrays of shape ({self.input_size},)")
            self.net.insert(0, InputScale(low, high))
        self.optimizer_name = optimizer
        self.optimizer = OPTIMIZERS[optimizer](self.net.parameters(), lr=self.lr)
        self.n_fits = 0
        self.version = 0  # bumped whenever the weights change (fit, load): invalidates fast forwards
        self.net.eval()

    # ------------------------------------------------------------------ training
    def fit(self, buffer: Any, changed: np.ndarray | None = None, plan: RefitPlan | None = None,
            on_epoch: EpochFn | None = None) -> dict[str, float]:
        """Train on the buffer (windows -> -M); returns train/val MSE and N.

        ``changed`` (row indices that are new or whose M changed since the last fit) switches a model
        that has been fitted before to :meth:`fit_incremental`; without it every epoch covers all of B
        (the reference's behaviour). ``on_epoch(done, most)`` after each epoch.
        """
        x_np, m_np = buffer_arrays(buffer)
        if changed is not None:
            return self.fit_incremental(x_np, -m_np, changed, plan, on_epoch)
        return self.fit_arrays(x_np, -m_np, on_epoch)

    def fit_arrays(self, x_np: np.ndarray, y_np: np.ndarray, on_epoch: EpochFn | None = None) -> dict[str, float]:
        """Train on explicit inputs/targets (the shaping targets are ``-M``), every row in every epoch."""
        n = self._check(x_np)
        if n == 0:
            return {"train_loss": float("nan"), "val_loss": float("nan"), "n": 0}
        rng = np.random.default_rng(self.seed + 7919 * self.n_fits)
        perm = rng.permutation(n)
        n_val = int(round(n * self.val_fraction)) if n >= 5 else 0
        val_idx, train_idx = perm[:n_val], perm[n_val:]
        return self._train(x_np, y_np, lambda _epoch: train_idx, val_idx, n, on_epoch=on_epoch)

    def fit_incremental(self, x_np: np.ndarray, y_np: np.ndarray, changed: np.ndarray,
                        plan: "RefitPlan | None" = None, on_epoch: EpochFn | None = None) -> dict[str, float]:
        """Continue from the current weights where B changed, rehearsing the rest, until validation stalls.

        An epoch is a window of at most ``plan.rows_per_epoch`` changed rows (a fresh permutation, taken
        in turn, so every changed row is seen once every ⌈changed / rows_per_epoch⌉ epochs) plus a new
        random sample of the unchanged rows, ``max(plan.rehearsal × that, plan.min_rehearsal)`` of them,
        so the old targets stay learnt while a refit costs what changed instead of O(|B|). Validation
        holds out ``val_fraction`` of both parts (each capped at ``plan.val_rows``); its loss weights the
        two parts by their share of B, so it estimates the MSE over all of B like the full refit's. The
        fit stops once that loss has not improved by ``plan.min_improvement`` (relative) for
        ``plan.patience`` epochs, or after ``plan.max_epochs``, and keeps the best epoch's weights.
        The row budget, not a clock, decides, so a refit is the same on any machine.
        """
        plan = plan or RefitPlan()
        n = self._check(x_np)
        changed = np.unique(np.asarray(changed, dtype=np.int64))
        if n == 0 or len(changed) == 0:
            return {"train_loss": float("nan"), "val_loss": float("nan"), "n": n, "n_per_epoch": 0,
                    "epochs": 0, "rows_trained": 0}
        rng = np.random.default_rng(self.seed + 7919 * self.n_fits)
        is_changed = np.zeros(n, bool)
        is_changed[changed] = True
        old = np.flatnonzero(~is_changed)
        new_perm, old_perm = rng.permutation(changed), rng.permutation(old)
        nv_new = min(int(round(len(new_perm) * self.val_fraction)), plan.val_rows)
        nv_old = min(int(round(len(old_perm) * self.val_fraction)), plan.val_rows)
        val_new, new_tr = new_perm[:nv_new], new_perm[nv_new:]
        val_old, old_pool = old_perm[:nv_old], old_perm[nv_old:]
        w_new = len(changed) / n  # the parts' shares of B weight their validation losses
        take = min(len(new_tr), plan.rows_per_epoch)
        n_old = min(len(old_pool), max(int(round(plan.rehearsal * take)), plan.min_rehearsal))
        order = {"perm": rng.permutation(new_tr), "pos": 0}

        def rows(_epoch: int) -> np.ndarray:
            perm, pos = order["perm"], order["pos"]
            if pos + take > len(perm):  # wrap around with a fresh order
                perm, pos = rng.permutation(new_tr), 0
            order["perm"], order["pos"] = perm, pos + take
            part = perm[pos:pos + take]
            return np.concatenate([part, rng.choice(old_pool, n_old, replace=False)]) if n_old else part

        def val_loss(net_out: Callable[[np.ndarray], torch.Tensor], y: torch.Tensor) -> float:
            parts = [(w_new, val_new), (1.0 - w_new, val_old)]
            loss, weight = 0.0, 0.0
            for w, idx in parts:
                if len(idx) and w > 0:
                    vi = torch.from_numpy(idx)
                    loss += w * float(torch.mean((net_out(vi) - y[vi]) ** 2))
                    weight += w
            return loss / weight if weight else float("nan")

        res = self._train(x_np, y_np, rows, None, n, epochs=plan.max_epochs, val_fn=val_loss,
                          patience=plan.patience, min_improvement=plan.min_improvement,
                          target_loss=plan.target_loss, plateau_lr_factor=plan.plateau_lr_factor, on_epoch=on_epoch)
        res["n_per_epoch"] = take + n_old
        res["changed"] = int(len(changed))
        return res

    def _check(self, x_np: np.ndarray) -> int:
        if x_np.shape[0] and x_np.shape[1] != self.input_size:
            raise ValueError(f"windows have size {x_np.shape[1]}, model expects {self.input_size}")
        return int(x_np.shape[0])

    def _train(self, x_np: np.ndarray, y_np: np.ndarray, epoch_rows: Callable[[int], np.ndarray],
               val_idx: np.ndarray | None, n: int, epochs: int | None = None,
               val_fn: Callable[[Callable[[torch.Tensor], torch.Tensor], torch.Tensor], float] | None = None,
               patience: int | None = None, min_improvement: float = 0.0,
               target_loss: float = 0.0, plateau_lr_factor: float = 1.0,
               on_epoch: EpochFn | None = None) -> dict[str, float]:
        """Minibatch RMSprop over ``epoch_rows(epoch)`` for ``epochs`` (default ``self.epochs``) epochs.

        Without ``patience``: a fixed number of epochs, then the MSE on ``val_idx`` (the reference).
        With it: ``val_fn`` after every epoch; stop after ``patience`` epochs without a relative
        improvement of ``min_improvement``, or once it is below ``target_loss``, and restore the best
        epoch's weights.
        """
        x = torch.from_numpy(np.ascontiguousarray(x_np, dtype=np.float32))
        y = torch.from_numpy(np.ascontiguousarray(y_np, dtype=np.float32)).reshape(-1, 1)
        gen = torch.Generator().manual_seed(self.seed + self.n_fits)
        loss_fn = nn.MSELoss()
        epochs = self.epochs if epochs is None else int(epochs)

        def evaluate(idx: torch.Tensor) -> torch.Tensor:
            return self.net(x[idx])

        train_loss, best, best_state, since_best = float("nan"), float("inf"), None, 0
        done, rows_trained, history = 0, 0, []
        for epoch in range(epochs):
            idx = torch.from_numpy(np.asarray(epoch_rows(epoch), dtype=np.int64))
            idx = idx[torch.randperm(len(idx), generator=gen)]
            x_ep, y_ep = x[idx], y[idx]
            self.net.train()
            total, count = 0.0, 0
            for s in range(0, len(idx), self.batch_size):
                xb, yb = x_ep[s:s + self.batch_size], y_ep[s:s + self.batch_size]
                self.optimizer.zero_grad(set_to_none=True)
                loss = loss_fn(self.net(xb), yb)
                loss.backward()
                self.optimizer.step()
                total += float(loss.detach()) * len(xb)
                count += len(xb)
            train_loss = total / max(count, 1)
            done, rows_trained = epoch + 1, rows_trained + count
            if on_epoch is not None:
                on_epoch(done, epochs)
            if patience is None or val_fn is None:
                continue
            self.net.eval()
            with torch.inference_mode():
                v = val_fn(evaluate, y)
            history.append(v)
            if v < best * (1.0 - min_improvement) or best_state is None:
                since_best = 0
            else:
                since_best += 1
                for group in self.optimizer.param_groups:
                    group["lr"] *= plateau_lr_factor
            if v < best:
                best, best_state = v, {k: t.detach().clone() for k, t in self.net.state_dict().items()}
            if since_best >= patience or best <= target_loss:
                break
        if best_state is not None:
            self.net.load_state_dict(best_state)
        for group in self.optimizer.param_groups:  # the next refit starts at the base rate again
            group["lr"] = self.lr
        self.net.eval()
        self.n_fits += 1
        self.version += 1
        res = {"train_loss": train_loss, "val_loss": float("nan"), "n": n, "epochs": done,
               "rows_trained": rows_trained}
        if patience is not None and val_fn is not None:
            res["val_loss"] = best
            res["val_history"] = history
        elif val_idx is not None and len(val_idx):
            with torch.inference_mode():
                vi = torch.from_numpy(np.asarray(val_idx, dtype=np.int64))
                res["val_loss"] = float(loss_fn(self.net(x[vi]), y[vi]))
        return res

    # ---------------------------------------------------------------- inference
    def predict(self, windows: np.ndarray) -> np.ndarray:
        """R_s of each window: (N, size) -> (N,) float32, no autograd."""
        x = torch.from_numpy(np.ascontiguousarray(windows, dtype=np.float32))
        with torch.inference_mode():
            out = self.net(x.reshape(-1, self.input_size))
        return out.reshape(-1).numpy()

    def fast_forward(self, rows: int) -> Callable[[np.ndarray], np.ndarray]:
        """A numpy forward for exactly ``rows`` windows with preallocated buffers (per-step hot path).

        On this machine a 5-row torch forward costs ≈ 75–130 µs (most of it ``inference_mode`` entry
        and per-op dispatch); this costs ≈ 40–60 µs. It snapshots the current weights: rebuild it when
        ``version`` changes. Returns a view into its own buffer of shape (rows,).
        """
        layers = [(m.weight.detach().numpy().T.copy(), m.bias.detach().numpy().copy())
                  for m in self.net if isinstance(m, nn.Linear)]
        if self.scaled:  # fold (x - low) * inv_span into the first layer
            sc = self.net[0]
            w0, b0 = layers[0]
            inv, low = sc.inv_span.numpy(), sc.low.numpy()
            layers[0] = ((w0 * inv[:, None]).astype(np.float32), (b0 - (low * inv) @ w0).astype(np.float32))
        bufs = [np.empty((rows, w.shape[1]), dtype=np.float32) for w, _ in layers]
        last = len(layers) - 1

        def forward(x: np.ndarray) -> np.ndarray:
            a = x
            for j, (w, b) in enumerate(layers):
                out = bufs[j]
                np.matmul(a, w, out=out)
                out += b
                if j < last:
                    np.maximum(out, 0.0, out=out)
                a = out
            return a[:, 0]
        return forward

    # ---------------------------------------------------------------- persistence
    def state(self) -> dict[str, Any]:
        return {"input_size": self.input_size, "seed": self.seed, "n_fits": self.n_fits,
                "net": self.net.state_dict(), "optimizer": self.optimizer.state_dict(),
                "hparams": {"epochs": self.epochs, "batch_size": self.batch_size, "lr": self.lr,
                            "val_fraction": self.val_fraction, "optimizer": self.optimizer_name},
                "scaled": self.scaled}

    def save(self, path: str | Path) -> None:
        """Atomic save (:func:`~iters.core.atomic.atomic_path`)."""
        with atomic_path(path) as tmp:
            torch.save(self.state(), tmp)

    @classmethod
    def load(cls, path: str | Path) -> "RewardModel":
        st = torch.load(Path(path), map_location="cpu", weights_only=False)
        bounds = None
        if st.get("scaled"):  # placeholders: the real low/inv_span come with the state dict
            bounds = (np.zeros(st["input_size"], np.float32), np.ones(st["input_size"], np.float32))
        model = cls(st["input_size"], st["seed"], **st.get("hparams", {}), input_bounds=bounds)
        model.net.load_state_dict(st["net"])
        model.optimizer.load_state_dict(st["optimizer"])
        model.n_fits = st["n_fits"]
        model.version = st["n_fits"]
        model.net.eval()
        return model
