"""wavebreak: the traffic PDEs (ARZ and LWR) with autonomous vehicles (AVs) as moving bottlenecks, as
Gymnasium environments, and the policies ``learner train`` trains, from Python.

The simulator is the compiled Rust core of the wavebreak workspace (``sim``), not a Python
re-implementation: the same scenario, seed and actions give the same trajectory as
``learner simulate``.

- :func:`make` -> :class:`WavebreakEnv` (a ``gymnasium.Env``): one road.
- :func:`make_vec` -> :class:`WavebreakVecEnv` (a ``gymnasium.vector.VectorEnv``): many roads
  stepped by one Rust call with the GIL released.
- :func:`make_parallel` -> :class:`WavebreakParallelEnv` (a PettingZoo ``ParallelEnv``): every AV
  of a road is an agent; AVs that arrive with the traffic appear, and leave at the exit.
- :class:`Policy`: a trained policy loaded from a checkpoint or run directory.
- :func:`builtin_scenarios`: the built-in scenario names (data-driven ``ngsim-*`` included).
- :func:`instruction_sets`: the instruction set the PDE loops run with (AVX-512, AVX2 or
  baseline x86-64, chosen at run time; ``WAVEBREAK_SIMD`` caps it) and those the CPU has.

A scenario is a built-in name (``"shockwave"``), a path to a scenario TOML file, or the TOML
text itself (docs/scenarios.md has the format). Errors raise :class:`ScenarioError` (a
``ValueError``) with the message the CLI prints; invalid actions (NaN, wrong shape) raise
``ValueError``; stepping an ended episode raises :class:`ResetNeeded`.
"""

from ._wavebreak import (
    CheckpointError,
    ResetNeeded,
    ScenarioError,
    __version__,
    builtin_scenarios,
    instruction_sets,
    metric_names,
    summary_names,
)
from .env import WavebreakEnv, make
from .parallel import WavebreakParallelEnv, make_parallel
from .policy import Policy
from .vector import WavebreakVecEnv, make_vec

__all__ = [
    "WavebreakParallelEnv",
    "make_parallel",
    "CheckpointError",
    "Policy",
    "ResetNeeded",
    "ScenarioError",
    "WavebreakEnv",
    "WavebreakVecEnv",
    "__version__",
    "builtin_scenarios",
    "instruction_sets",
    "make",
    "make_vec",
    "metric_names",
    "summary_names",
]
