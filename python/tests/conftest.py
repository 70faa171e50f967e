"""Fixtures of the wavebreak Python tests: the `learner` binary of this workspace (built by
cargo if needed) and a checkpoint written by the Rust learner."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

#: Two PPO updates of 20 samples with 8-wide networks on the shockwave scenario.
TINY_TRAIN = """
scenario = "shockwave"
n_envs = 2
rollout_steps = 10
total_env_steps = 40
checkpoint_every = 1
eval_episodes = 1
[ppo]
actor_hidden = [8]
critic_hidden = [8]
update_epochs = 1
n_minibatches = 2
"""


def target_dir() -> Path:
    t = os.environ.get("CARGO_TARGET_DIR")
    return Path(t) if t else REPO / "target"


@pytest.fixture(scope="session")
def learner_bin() -> Path:
    """The `learner` CLI of this workspace: `WAVEBREAK_LEARNER` (`cargo xtask test` sets it to
    the binary `cargo nextest run --workspace` just built), else `cargo build -p learner-cli --bin
    learner` (dev profile)."""
    given = os.environ.get("WAVEBREAK_LEARNER")
    if given:
        exe = Path(given)
        assert exe.is_file(), f"WAVEBREAK_LEARNER={given}: no such file"
        return exe
    subprocess.run(
        ["cargo", "build", "--quiet", "-p", "learner-cli", "--bin", "learner"],
        cwd=REPO,
        check=True,
    )
    exe = target_dir() / "debug" / "learner"
    assert exe.is_file(), exe
    return exe


def run_learner(learner_bin: Path, *args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    env.pop("WAVEBREAK_TOKEN", None)
    out = subprocess.run(
        [str(learner_bin), *args], cwd=REPO, env=env, capture_output=True, text=True, timeout=600
    )
    if check:
        assert out.returncode == 0, f"learner {' '.join(args)}: {out.returncode}\n{out.stdout}\n{out.stderr}"
    return out


@pytest.fixture(scope="session")
def trained_run(learner_bin: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run directory written by `learner train --local` (two tiny PPO updates)."""
    d = tmp_path_factory.mktemp("train")
    config = d / "tiny.toml"
    config.write_text(TINY_TRAIN)
    run = d / "run"
    run_learner(
        learner_bin,
        "train",
        "--local",
        "--config",
        str(config),
        "--run-dir",
        str(run),
        "--dashboard",
        "127.0.0.1:0",
    )
    assert (run / "checkpoints").is_dir(), list(run.iterdir())
    return run
