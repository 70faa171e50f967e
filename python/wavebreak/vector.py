"""Many wavebreak roads as a ``gymnasium.vector.VectorEnv`` backed by ``sim::VecEnv``."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from . import _common
from ._wavebreak import VecEnvCore


class WavebreakVecEnv(gym.vector.VectorEnv):
    """``num_envs`` roads of one scenario, stepped together by one Rust call (``sim::VecEnv``).

    Speed: ``step`` hands the whole ``(num_envs, n_avs)`` action array to Rust, which releases
    the GIL and steps every road; observations, rewards, ``terminated`` and ``truncated`` are
    NumPy views of the simulator's own buffers, written in place by Rust, so nothing is copied
    per step. With ``copy=False`` (the default) the arrays returned by ``reset``/``step`` are
    those read-only views and **change at the next step**: copy them (``obs.copy()``) to keep
    them; ``copy=True`` returns fresh copies instead, as Gymnasium's ``SyncVectorEnv`` does.

    Spaces: as :class:`wavebreak.WavebreakEnv`, batched (``single_observation_space`` is
    ``Box(0, 1, (sensors + 2 n_avs,), float32)``, ``single_action_space`` ``Box(0, 1, (n_avs,),
    float32)``). Rewards are float32.

    Autoreset: Gymnasium 1.x ``AutoresetMode.SAME_STEP`` (``metadata["autoreset_mode"]``). An
    episode ends only by the time limit (``terminated`` is always False); on the step where env
    ``i`` reaches it, ``truncated[i]`` is True, the returned ``obs[i]`` is already the *first*
    observation of env ``i``'s next episode, and its last observation is
    ``info["final_obs"][i]`` (an object array, None elsewhere; mask ``info["_final_obs"]``).
    There is no extra reset step: the next ``step`` acts on the new episode. Episode k of env e
    starts from the seed ``sim::episode_seed(seed, e, k)``.

    ``info`` of every step: each step metric (``min_flux``, ``mean_flux``, ``ego_speed``,
    ``avg_speed``, ``speed_tv``, ``speed_std`` (across vehicles), ``throughput``, and any field the simulator adds)
    as a ``(num_envs,)`` float64 array with its all-True mask ``_name``; when episodes end,
    ``info["episode"]`` holds the episode summaries (``episode_return``, ``length``, means of the
    metrics; ``(num_envs,)`` arrays, 0 where no episode ended) with mask ``info["_episode"]``, and
    ``info["final_info"]`` the single-env info of the ending step (metrics and ``episode``) with
    mask ``info["_final_info"]``.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        scenario: str = "shockwave",
        num_envs: int = 8,
        seed: int | None = None,
        copy: bool = False,
        **overrides: Any,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
            raise TypeError(f"num_envs = {num_envs!r}: expected an integer")
        seed = 0 if seed is None else _common.check_seed(seed)
        self._core = VecEnvCore(str(scenario), int(num_envs), seed, _common.overrides_json(overrides))
        self.num_envs = int(num_envs)
        #: Scenario facts, as :attr:`wavebreak.WavebreakEnv.scenario`.
        self.scenario: dict[str, Any] = self._core.describe()
        self.single_observation_space, self.single_action_space = _common.spaces_for(self.scenario)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self.copy = bool(copy)
        self._obs, self._rewards, self._terminated, self._truncated, self._final_obs = self._core.views()
        self._metric_names = list(self._core.metric_names)
        self._summary_names = list(self._core.summary_names)
        self._all = np.ones(self.num_envs, dtype=bool)
        self._all.setflags(write=False)
        self._act_shape = (self.num_envs, self.scenario["act_dim"])

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Starts new episodes. ``seed`` (an int) restarts every env from episode 0 of that seed,
        as a new ``make_vec(..., seed=seed)``; without a seed, every env that has taken a step
        moves on to its next episode. ``info["seed"]`` is the seed in use."""
        if isinstance(seed, (list, tuple)):
            raise TypeError(
                "seed: expected one integer (env e's episodes are seeded from it by sim::episode_seed), not a list"
            )
        if seed is not None:
            self._np_random, self._np_random_seed = gym.utils.seeding.np_random(_common.check_seed(seed) % 2**63)
            self._core.reset(_common.check_seed(seed))
        else:
            self._core.reset(None)
        return self._out(self._obs), {}

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Steps every env with ``actions`` (``(num_envs, n_avs)``; fractions of V_max)."""
        a = np.ascontiguousarray(actions, dtype=np.float32)
        if a.shape != self._act_shape:
            if a.size == self._act_shape[0] * self._act_shape[1]:
                a = a.reshape(self._act_shape)
            else:
                raise ValueError(
                    f"actions of shape {np.shape(actions)}: expected {self._act_shape} (num_envs, n_avs)"
                )
        metrics, summaries = self._core.step(a)
        info: dict[str, Any] = {}
        for k, name in enumerate(self._metric_names):
            info[name] = metrics[k]
            info["_" + name] = self._all
        if summaries is not None:
            done = self._truncated | self._terminated
            episode = {name: summaries[k] for k, name in enumerate(self._summary_names)}
            for name in self._summary_names:
                episode["_" + name] = done
            info["episode"] = episode
            info["_episode"] = done
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                final_obs[i] = self._final_obs[i].copy()
            info["final_obs"] = final_obs
            info["_final_obs"] = done
            final_info: dict[str, Any] = {}
            for k, name in enumerate(self._metric_names):
                final_info[name] = np.where(done, metrics[k], 0.0)
                final_info["_" + name] = done
            final_info["episode"] = episode
            final_info["_episode"] = done
            info["final_info"] = final_info
            info["_final_info"] = done
        return (
            self._out(self._obs),
            self._out(self._rewards),
            self._out(self._terminated),
            self._out(self._truncated),
            info,
        )

    def _out(self, a: np.ndarray) -> np.ndarray:
        return a.copy() if self.copy else a

    def density(self, env: int) -> np.ndarray:
        """Cell densities of env ``env`` now, in the scenario's units (a copy)."""
        return self._core.density(int(env))

    def close_extras(self, **kwargs: Any) -> None:
        """Nothing to release: the simulator's memory goes with the object."""


def make_vec(
    scenario: str = "shockwave",
    num_envs: int = 8,
    seed: int | None = None,
    copy: bool = False,
    **overrides: Any,
) -> WavebreakVecEnv:
    """A :class:`WavebreakVecEnv` of ``num_envs`` roads of ``scenario`` (built-in name, path,
    or TOML text), seeded from ``seed`` (default 0), with the scenario ``overrides`` of
    :func:`wavebreak.make`. See :class:`WavebreakVecEnv` for the autoreset semantics and the
    in-place arrays (``copy``)."""
    return WavebreakVecEnv(scenario, num_envs, seed=seed, copy=copy, **overrides)
