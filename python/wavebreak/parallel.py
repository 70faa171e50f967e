"""A wavebreak road whose AVs are agents, as a PettingZoo ``ParallelEnv``.

Mixed autonomy on an open road: AVs arrive with the traffic (``[inflow] av_share``) and leave at
the exit, so agents appear and leave during an episode (PettingZoo's convention for such
environments). Each agent is one AV, named ``av_<id>`` (the id is unique within the episode and
never reused), with its own observation in its own frame (``[control] observation = "agent"``:
density and speed bins over a window ahead of the AV, and behind it if configured, its own
speed, the gap to the next AV ahead and its position, all in [0, 1]) and its own action (its
desired speed as a fraction of V_max). Rewards follow ``[control] reward`` ("global": the road's
step reward for every agent; "local": the same terms over the AV's window).
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces

from . import _common
from ._wavebreak import ParallelEnvCore

try:  # PettingZoo is optional: the class is a ParallelEnv when it is installed.
    from pettingzoo import ParallelEnv as _Base
except ImportError:  # pragma: no cover - exercised only without pettingzoo
    _Base = object


def _name(i: int) -> str:
    return f"av_{int(i)}"


class WavebreakParallelEnv(_Base):  # type: ignore[misc]
    """The AVs of one road as agents (see the module docstring).

    - ``agents``: the AVs on the road now; ``possible_agents``: ``av_0`` up to an upper bound on
      the ids of one episode (every vehicle the entrance can admit, as if each were an AV).
    - ``observation_space(agent)``: ``Box(0, 1, (obs_dim,), float32)``, the same object for
      every agent; ``action_space(agent)``: ``Box(0, 1, (1,), float32)``.
    - ``step(actions)``: a dict of actions for the agents present (a missing agent keeps its
      last command); returns dicts keyed by those agents: observation (for an AV that left the
      road, the observation it acted on), reward, ``terminated`` (it passed the exit),
      ``truncated`` (the episode's time limit), info; agents that arrived during the step
      appear in ``agents``, and in the returned dicts with their first observation, reward 0,
      not terminated or truncated, and ``info["arrived"] = True``.
    """

    metadata = {"name": "wavebreak_parallel_v0", "render_modes": []}

    def __init__(self, scenario: str = "highway-waves-agents", seed: int | None = None, **overrides: Any) -> None:
        """``scenario``: a built-in name, a path or TOML text with ``[control] observation =
        "agent"``; ``overrides`` as for :func:`wavebreak.make`."""
        self._core = ParallelEnvCore(str(scenario), _common.overrides_json(overrides))
        self.render_mode = None
        self._obs_space = spaces.Box(0.0, 1.0, (self._core.obs_dim,), np.float32)
        self._act_space = spaces.Box(0.0, 1.0, (1,), np.float32)
        self.possible_agents = [_name(i) for i in range(self._core.id_bound)]
        self.agents: list[str] = []
        self._ids: list[int] = []
        self._last: dict[str, float] = {}
        self._first_seed = None if seed is None else _common.check_seed(seed)
        self._rng = np.random.default_rng(seed)

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_space

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Box:
        return self._act_space

    def _present(self, ids: list[int], obs: np.ndarray) -> dict[str, np.ndarray]:
        self._ids = list(ids)
        self.agents = [_name(i) for i in ids]
        return {a: obs[r] for r, a in enumerate(self.agents)}

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Starts an episode from ``seed`` (else the constructor's on the first reset, else a
        seed drawn from the environment's generator). ``infos[agent]["seed"]`` is the seed."""
        if seed is not None:
            s = _common.check_seed(seed)
            self._rng = np.random.default_rng(seed)
        elif self._first_seed is not None:
            s, self._first_seed = self._first_seed, None
        else:
            s = int(self._rng.integers(0, 2**63))
        ids, obs = self._core.reset(s)
        observations = self._present(ids, obs)
        self._last = {}
        return observations, {a: {"seed": s} for a in self.agents}

    def step(self, actions: dict[str, Any]):
        """One control step of every agent present (see the class docstring)."""
        a = np.empty(len(self.agents), dtype=np.float32)
        for r, agent in enumerate(self.agents):
            if agent in actions:
                v = np.asarray(actions[agent], dtype=np.float32).reshape(-1)
                if v.shape != (1,):
                    raise ValueError(
                        f"action of {agent}: expected one value (its desired speed / V_max), got shape {np.shape(actions[agent])}"
                    )
                a[r] = v[0]
                self._last[agent] = float(v[0])
            else:
                a[r] = self._last.get(agent, 1.0)
        ids, rewards, terminated, truncated, final_obs, (new_ids, new_obs), over = self._core.step(a)
        observations: dict[str, np.ndarray] = {}
        rew: dict[str, float] = {}
        term: dict[str, bool] = {}
        trunc: dict[str, bool] = {}
        infos: dict[str, dict[str, Any]] = {}
        for r, i in enumerate(ids):
            agent = _name(i)
            observations[agent] = final_obs[r]
            rew[agent] = float(rewards[r])
            term[agent] = bool(terminated[r])
            trunc[agent] = bool(truncated[r])
            infos[agent] = {}
        if over:
            # The time limit: every agent is done, none is left.
            self.agents, self._ids = [], []
        else:
            present = self._present(new_ids, new_obs)
            for agent, o in present.items():
                if agent not in observations:
                    # Arrived during the step: its first observation, no reward yet, live.
                    observations[agent] = o
                    rew[agent] = 0.0
                    term[agent] = False
                    trunc[agent] = False
                    infos[agent] = {"arrived": True}
        return observations, rew, term, trunc, infos

    def close(self) -> None:
        pass


def make_parallel(scenario: str = "highway-waves-agents", seed: int | None = None, **overrides: Any) -> WavebreakParallelEnv:
    """A :class:`WavebreakParallelEnv` of ``scenario`` (PettingZoo's ``ParallelEnv`` for the
    multi-agent convention; ``pettingzoo.test.parallel_api_test`` passes on it)."""
    return WavebreakParallelEnv(scenario, seed=seed, **overrides)
