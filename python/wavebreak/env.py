"""One wavebreak road as a ``gymnasium.Env``."""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from . import _common
from ._wavebreak import EnvCore

#: Size in pixels of ``render()``'s picture, as ``learner simulate`` draws ``time_space.png``.
RENDER_SIZE = (900, 520)


class WavebreakEnv(gym.Env[np.ndarray, np.ndarray]):
    """One road of a wavebreak scenario: the LWR PDE with its AVs, one control step per ``step``.

    Spaces (both ``float32`` ``Box``es with bounds 0 and 1):

    - ``observation_space``: ``(sensors + 2 * n_avs,)``, the mean density of each sensor bin /
      rho_max, then per AV (upstream first) its position / road length and its actual speed over
      the last control step / V_max;
    - ``action_space``: ``(n_avs,)``, each AV's desired speed as a fraction of V_max, held for one
      control interval. Finite values outside [0, 1] are clamped by the simulator; NaN or
      infinite values raise ``ValueError`` and the state does not move.

    Reward: r = w1 Phi + w2 V_ego - w3 TV(v) with the scenario's ``reward_weights`` (min flux,
    mean AV speed, total variation of speed; normalized units).

    Episodes end only by the time limit: ``terminated`` is always False, ``truncated`` is True on
    the ``episode_steps``-th step; a further ``step`` raises :class:`wavebreak.ResetNeeded`.

    ``info`` of every step holds the step metrics (``sim::StepMetrics``: ``min_flux``,
    ``mean_flux``, ``ego_speed``, ``avg_speed``, ``speed_tv``, ``speed_std`` (across vehicles), ``throughput``, and
    any field the simulator adds), as floats; on the last step ``info["episode"]`` is the episode
    summary (``sim::EpisodeSummary``: ``episode_return``, ``length``, means of the metrics).

    ``render()`` (with ``render_mode="rgb_array"``) returns the time-space diagram of the episode
    so far as an ``(520, 900, 3)`` uint8 array: the picture ``learner simulate`` writes to
    ``time_space.png`` (density over time and position, AV trajectories over it), sampled at
    every control step.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        scenario: str = "shockwave",
        seed: int | None = None,
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        """``scenario``: a built-in name, a path to a scenario TOML file, or TOML text.
        ``seed``: the seed of the first episode when ``reset()`` is called without one.
        ``overrides``: scenario keys to change (see :func:`wavebreak.make`)."""
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode = {render_mode!r}: expected None or one of {self.metadata['render_modes']}"
            )
        self.render_mode = render_mode
        self._core = EnvCore(
            str(scenario), _common.overrides_json(overrides), render_mode == "rgb_array"
        )
        #: Scenario facts: name, origin, obs_dim, act_dim, n_avs, cells, length, v_max, rho_max,
        #: ring, episode_steps, control_interval, substeps, dt, horizon, reward_weights,
        #: av_speeds (the scenario's own AV speeds, fractions of V_max) and its TOML text.
        self.scenario: dict[str, Any] = self._core.describe()
        self.observation_space, self.action_space = _common.spaces_for(self.scenario)
        self._first_seed = None if seed is None else _common.check_seed(seed)
        self._act_dim = self.scenario["act_dim"]

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Starts an episode. With ``seed``, the episode's initial data are drawn from that seed
        (the ``--seed`` of ``learner simulate``) and ``np_random`` is re-seeded; without, from the
        constructor's ``seed`` on the first reset, else from a seed drawn from ``np_random``.
        ``info["seed"]`` is the episode seed used."""
        super().reset(seed=seed)
        if seed is not None:
            episode_seed = _common.check_seed(seed)
        elif self._first_seed is not None:
            episode_seed = self._first_seed
        else:
            episode_seed = int(self.np_random.integers(0, 2**63))
        self._first_seed = None
        obs = self._core.reset(episode_seed)
        return obs, {"seed": episode_seed}

    def step(
        self, action: Any
    ) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Applies ``action`` (``(n_avs,)`` desired speeds, fractions of V_max) for one control step."""
        a = np.ascontiguousarray(action, dtype=np.float32).reshape(-1)
        if a.shape != (self._act_dim,):
            raise ValueError(
                f"action of shape {np.shape(action)}: expected ({self._act_dim},) (one desired speed per AV)"
            )
        obs, reward, terminated, truncated, metrics, summary = self._core.step(a)
        info: dict[str, Any] = metrics
        if summary is not None:
            info["episode"] = summary
        return obs, reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        """The time-space diagram so far as an RGB array (``render_mode="rgb_array"``), else None."""
        if self.render_mode != "rgb_array":
            return None
        return self._core.render_rgb(*RENDER_SIZE)

    def density(self) -> np.ndarray:
        """Cell densities now, in the scenario's units (a copy), ``(cells,)`` float64."""
        return self._core.density()

    def av_positions(self) -> list[float]:
        """AV positions now (unwrapped on a ring)."""
        return self._core.av_positions()

    @property
    def time(self) -> float:
        """Simulated time of the current episode."""
        return self._core.time()

    @property
    def steps_taken(self) -> int:
        """Control steps taken in the current episode."""
        return self._core.steps()

    def summary(self) -> dict[str, float]:
        """The episode summary so far (``sim::EpisodeSummary``)."""
        return self._core.summary()


def make(
    scenario: str = "shockwave",
    seed: int | None = None,
    render_mode: str | None = None,
    **overrides: Any,
) -> WavebreakEnv:
    """A :class:`WavebreakEnv` of ``scenario`` (built-in name, path, or TOML text).

    ``seed`` seeds the first episode (``reset()`` without a seed); ``reset(seed=s)`` gives the
    episode ``learner simulate --seed s`` runs. ``overrides`` change scenario keys before
    validation, e.g. ``reward_weights=[1, 0, 0]`` or ``time={"horizon": 0.9}`` (a dict is
    merged into that table of the scenario file); an invalid value raises
    :class:`wavebreak.ScenarioError` naming the field, as a file would.

    The environment is not wrapped in ``TimeLimit`` or ``OrderEnforcing``: the time limit is
    the simulator's own (``truncated``), and stepping after it raises
    :class:`wavebreak.ResetNeeded`.
    """
    return WavebreakEnv(scenario, seed=seed, render_mode=render_mode, **overrides)
