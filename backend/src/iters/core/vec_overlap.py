"""DQN whose gradient steps run while the env processes step (n_envs > 1): ``OverlapDQN``.

With n env processes (a SubprocVecEnv, training.py) plain SB3 does, per vec-step t (train_freq = 1):
pick the actions, ``env.step`` (the main process waits for the processes), store the n transitions,
``_on_step`` (target network, ε), then, back in ``learn``, the gradient steps G_t; only then the actions of
t+1. The env processes sit idle during G_t and the main process during the env step. ``OverlapDQN`` runs
G_t between ``env.step_async`` and ``env.step_wait`` of vec-step t instead, so the two overlap:

    plain:    a_t = π(s_t) | step_async, step_wait | store t | _on_step(t) | G_t              | a_{t+1} ...
    overlap:  a_t = π(s_t) | step_async, [_on_step(t)'s target update, G_t], step_wait | store t | ε | a_{t+1} ...

What changes in the learning, exactly: G_t samples its batches from the replay buffer *without vec-step t's
n transitions* (they are stored after step_wait): its batch indices come from the same numpy generator in
the same order of calls, but over the rows before t; once the buffer is full, the row that t overwrites
still holds its old transition. Everything else is plain SB3's: G_t has as many steps, runs after the same
target network update (vec-step t's, done before G_t as in SB3) with the same learning rate, and the
policy that picks the actions of t+1 has G_t, as in plain SB3. The number of gradient steps
(``_n_updates``) and of transitions at every rollout start (where mid-chunk checkpoints are saved,
chunk_checkpoint.py) and at the end of every ``learn`` (the chunk's checkpoint) are plain SB3's: nothing
is owed past the vec-step it belongs to, so no checkpoint needs a flush. The results are deterministic per
seed, and the same whether the n envs step in processes or in a DummyVecEnv (the overlap is the order of
the computations, not a race).

Within vec-step t, callbacks' ``on_step``/``on_rollout_end`` see G_t (and the target update and progress
before it) done already (plain SB3: not yet), and SB3's logger records of G_t (``train/n_updates``,
``train/loss``) are there when an episode end of t dumps the logs. A callback that stops ``learn`` at
vec-step t (returns False) leaves G_t and t's target update done, which plain SB3 skips. The product stops a
chunk only by an exception (the worker's progress callback raises when its claim is lost; a killed worker)
and then resumes it from its mid-chunk checkpoint, taken at a rollout start, where the two agree.

Only with n_envs > 1 (any VecEnv: processes or a DummyVecEnv) and ``overlap_env_steps`` (default on; set it
False on an instance, or on the class, for plain SB3's order, as the benches' comparison arm does). With one
env every method is SB3's own, so a 1-env chunk is bitwise unchanged. ``train_freq`` counts vec-steps (SB3
allows episodes only with one env): G of a rollout of F vec-steps runs during the rollout's last env step.
The flags below are not saved with the model (a loaded model starts with none pending).
"""
from __future__ import annotations

from typing import Any

from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.type_aliases import RolloutReturn, TrainFreq, TrainFrequencyUnit
from stable_baselines3.common.utils import polyak_update, should_collect_more_steps
from stable_baselines3.common.vec_env import VecEnv

__all__ = ["OverlapDQN"]

_FLAGS = ("_prepaid_steps", "_target_updated")


class OverlapDQN(DQN):
    """SB3 DQN with the gradient steps of a vec-step run during its env step (module docstring)."""

    #: run the gradient steps during the env step (n_envs > 1); False: plain SB3's order
    overlap_env_steps: bool = True
    _prepaid_steps: int = 0  # gradient steps collect_rollouts ran that learn() is about to ask for
    _target_updated: bool = False  # this vec-step's _n_calls / target update ran before its gradient steps

    def _overlapping(self, env: VecEnv) -> bool:
        return bool(self.overlap_env_steps) and int(env.num_envs) > 1

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "overlap_env_steps", *_FLAGS]

    def learn(self, *args: Any, **kwargs: Any) -> Any:
        self._prepaid_steps, self._target_updated = 0, False  # nothing left from a learn that raised
        out = super().learn(*args, **kwargs)
        if self._prepaid_steps:
            raise RuntimeError(f"{self._prepaid_steps} gradient steps ran that learn() did not ask for")
        return out

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        if self._prepaid_steps:  # learn() after a rollout: its gradient steps ran during its last env step
            if int(gradient_steps) != self._prepaid_steps:
                raise RuntimeError(f"learn() asks for {gradient_steps} gradient steps after the rollout, "
                                   f"{self._prepaid_steps} ran during its last env step")
            self._prepaid_steps = 0
            return
        super().train(gradient_steps, batch_size)

    def _on_step(self) -> None:
        if self._target_updated:  # its target network part ran before the vec-step's gradient steps
            self._target_updated = False
            self.exploration_rate = self.exploration_schedule(self._current_progress_remaining)
            self.logger.record("rollout/exploration_rate", self.exploration_rate)
            return
        super()._on_step()

    def _update_target(self) -> None:
        """The target network part of DQN._on_step (one call per vec-step)."""
        self._n_calls += 1
        if self._n_calls % max(self.target_update_interval // self.n_envs, 1) == 0:
            polyak_update(self.q_net.parameters(), self.q_net_target.parameters(), self.tau)
            polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

    def _gradient_steps_after(self, num_timesteps: int, rollout_timesteps: int) -> int:
        """The gradient steps SB3's learn() runs after a rollout that ends at ``num_timesteps``."""
        if not (num_timesteps > 0 and num_timesteps > self.learning_starts):
            return 0
        steps = self.gradient_steps if self.gradient_steps >= 0 else rollout_timesteps
        return max(0, int(steps))

    def collect_rollouts(self, env: VecEnv, callback: BaseCallback, train_freq: TrainFreq,
                         replay_buffer: ReplayBuffer, action_noise: ActionNoise | None = None,
                         learning_starts: int = 0, log_interval: int | None = None) -> RolloutReturn:
        """SB3's OffPolicyAlgorithm.collect_rollouts (2.9.2), with ``env.step`` split into step_async and
        step_wait and, between them on a rollout's last vec-step, what SB3 runs next: the progress update,
        the target network part of ``_on_step`` and learn()'s gradient steps."""
        if not self._overlapping(env):
            return super().collect_rollouts(env, callback, train_freq, replay_buffer, action_noise,
                                            learning_starts, log_interval)
        if self._prepaid_steps or self._target_updated:
            raise RuntimeError("a rollout starts with the previous vec-step's overlap not consumed")
        # Switch to eval mode (this affects batch norm / dropout)
        self.policy.set_training_mode(False)

        num_collected_steps, num_collected_episodes = 0, 0

        assert isinstance(env, VecEnv), "You must pass a VecEnv"
        assert train_freq.frequency > 0, "Should at least collect one step or episode."
        assert train_freq.unit == TrainFrequencyUnit.STEP, "You must use only one env when doing episodic training."
        assert not self.use_sde, "DQN has no gSDE"

        callback.on_rollout_start()
        continue_training = True
        while should_collect_more_steps(train_freq, num_collected_steps, num_collected_episodes):
            # Select action randomly or according to policy
            actions, buffer_actions = self._sample_action(learning_starts, action_noise, env.num_envs)

            env.step_async(actions)
            # while the env processes step: the rollout's gradient steps (on its last vec-step), after what
            # SB3 does before them on this vec-step (progress for the learning rate, target network update)
            if not should_collect_more_steps(train_freq, num_collected_steps + 1, num_collected_episodes):
                after = self.num_timesteps + env.num_envs
                steps = self._gradient_steps_after(after, (num_collected_steps + 1) * env.num_envs)
                if steps > 0:
                    self._update_current_progress_remaining(after, self._total_timesteps)
                    self._update_target()
                    self._target_updated = True
                    super().train(gradient_steps=steps, batch_size=self.batch_size)
                    self._prepaid_steps = steps
                    self.policy.set_training_mode(False)
            new_obs, rewards, dones, infos = env.step_wait()

            self.num_timesteps += env.num_envs
            num_collected_steps += 1

            # Give access to local variables
            callback.update_locals(locals())
            # Only stop training if return value is False, not when it is None.
            if not callback.on_step():
                # learn() stops without the gradient steps: they (and the target update) stay done
                self._prepaid_steps, self._target_updated = 0, False
                return RolloutReturn(num_collected_steps * env.num_envs, num_collected_episodes, continue_training=False)

            # Retrieve reward and episode length if using Monitor wrapper
            self._update_info_buffer(infos, dones)

            # Store data in replay buffer (normalized action and unnormalized observation)
            self._store_transition(replay_buffer, buffer_actions, new_obs, rewards, dones, infos)  # type: ignore[arg-type]

            self._update_current_progress_remaining(self.num_timesteps, self._total_timesteps)

            # target network (unless done above) and exploration schedule
            self._on_step()

            for idx, done in enumerate(dones):
                if done:
                    # Update stats
                    num_collected_episodes += 1
                    self._episode_num += 1

                    if action_noise is not None:
                        action_noise.reset(indices=[idx])

                    # Log training infos
                    if log_interval is not None and self._episode_num % log_interval == 0:
                        self.dump_logs()
        callback.on_rollout_end()

        return RolloutReturn(num_collected_steps * env.num_envs, num_collected_episodes, continue_training)
