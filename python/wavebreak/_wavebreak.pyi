"""Type stubs of the compiled core ``wavebreak._wavebreak`` (PyO3). Use the Python layer
(:func:`wavebreak.make`, :func:`wavebreak.make_vec`, :class:`wavebreak.Policy`) rather than
these classes directly."""

from typing import Any

import numpy as np
import numpy.typing as npt

__version__: str

class ScenarioError(ValueError):
    """A scenario that cannot be loaded (the message names file, field, value and what was expected)."""

class CheckpointError(ValueError):
    """A checkpoint or run directory that cannot be loaded."""

class ResetNeeded(RuntimeError):
    """step() after the episode's time limit: call reset() first."""

def builtin_scenarios() -> list[str]:
    """The built-in scenario names (sim's, then the data-driven ngsim-* ones)."""

def scenario_toml(scenario: str, overrides_json: str | None = None) -> str:
    """The resolved scenario as TOML text."""

def metric_names() -> list[str]:
    """The step metrics' names (sim::StepMetrics fields, in order)."""

def summary_names() -> list[str]:
    """The episode summary's field names (sim::EpisodeSummary fields, in order)."""

class EnvCore:
    def __init__(self, scenario: str, overrides_json: str | None = None, record: bool = False) -> None: ...
    def reset(self, seed: int) -> npt.NDArray[np.float32]: ...
    def step(
        self, action: npt.NDArray[np.float32]
    ) -> tuple[npt.NDArray[np.float32], float, bool, bool, dict[str, float], dict[str, float] | None]: ...
    def render_rgb(self, width: int, height: int) -> npt.NDArray[np.uint8]: ...
    def summary(self) -> dict[str, float]: ...
    def describe(self) -> dict[str, Any]: ...
    def density(self) -> npt.NDArray[np.float64]: ...
    def av_positions(self) -> list[float]: ...
    def time(self) -> float: ...
    def steps(self) -> int: ...

class ParallelEnvCore:
    """One road whose AVs are agents (``[control] observation = "agent"``)."""

    obs_dim: int
    id_bound: int
    def __init__(self, scenario: str, overrides_json: str | None = None) -> None: ...
    def reset(self, seed: int) -> tuple[list[int], np.ndarray]: ...
    def step(
        self, actions: np.ndarray
    ) -> tuple[
        list[int], list[float], list[bool], list[bool], np.ndarray, tuple[list[int], np.ndarray], bool
    ]: ...
    def time(self) -> float: ...

class VecEnvCore:
    def __init__(self, scenario: str, n_envs: int, seed: int, overrides_json: str | None = None) -> None: ...
    def views(
        self,
    ) -> tuple[
        npt.NDArray[np.float32],
        npt.NDArray[np.float32],
        npt.NDArray[np.bool_],
        npt.NDArray[np.bool_],
        npt.NDArray[np.float32],
    ]: ...
    def reset(self, seed: int | None = None) -> None: ...
    def step(
        self, actions: npt.NDArray[np.float32]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64] | None]: ...
    @property
    def metric_names(self) -> list[str]: ...
    @property
    def summary_names(self) -> list[str]: ...
    @property
    def num_envs(self) -> int: ...
    def describe(self) -> dict[str, Any]: ...
    def density(self, e: int) -> npt.NDArray[np.float64]: ...

class PolicyCore:
    @staticmethod
    def load(path: str, select: str = "latest", seed: int = 0) -> PolicyCore: ...
    def act(
        self, obs: npt.NDArray[np.float32], deterministic: bool = True, clip: bool = True
    ) -> npt.NDArray[np.float32]: ...
    def values(self, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]: ...
    def seed(self, seed: int) -> None: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def act_dim(self) -> int: ...
    @property
    def version(self) -> int: ...
    @property
    def log_std(self) -> list[float]: ...
    @property
    def checkpoint(self) -> str: ...
    @property
    def train_scenario(self) -> str | None: ...

def instruction_sets() -> tuple[str, list[str]]:
    """(the instruction set the PDE loops run with, every set this CPU has): "baseline", "avx2",
    "avx512"; WAVEBREAK_SIMD caps the first; results are the same bit for bit under each."""

def episode_seed(seed: int, env: int, k: int) -> int:
    """The reset seed of episode k of env `env` in a vector environment seeded with `seed`."""
