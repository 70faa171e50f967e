"""wavebreak.make: Gymnasium's checker on every built-in scenario, spaces, info, render, errors."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import wavebreak

BUILTINS = wavebreak.builtin_scenarios()


def test_builtins_include_the_data_scenarios():
    assert BUILTINS[0] == "shockwave"
    for name in ["shockwave", "ring", "bottleneck", "ngsim-us101", "ngsim-i80"]:
        assert name in BUILTINS


@pytest.mark.parametrize("name", BUILTINS)
def test_check_env_passes_on_every_builtin(name):
    env = wavebreak.make(name)
    assert isinstance(env, gym.Env)
    check_env(env, skip_render_check=True)
    rgb = wavebreak.make(name, render_mode="rgb_array")
    check_env(rgb)


@pytest.mark.parametrize("name", BUILTINS)
def test_spaces_have_the_documented_bounds(name):
    env = wavebreak.make(name)
    s = env.scenario
    assert env.observation_space == gym.spaces.Box(0.0, 1.0, (s["sensors"] + 2 * s["n_avs"],), np.float32)
    assert env.action_space == gym.spaces.Box(0.0, 1.0, (s["n_avs"],), np.float32)
    obs, _ = env.reset(seed=1)
    assert obs.dtype == np.float32 and obs.shape == env.observation_space.shape
    for _ in range(3):
        obs, r, term, trunc, _ = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        assert math.isfinite(r) and term is False


def test_info_has_the_step_metrics_and_the_summary_at_the_end():
    env = wavebreak.make("shockwave")
    env.reset(seed=3)
    names = wavebreak.metric_names()
    for k in ["min_flux", "mean_flux", "ego_speed", "avg_speed", "speed_tv", "speed_std", "throughput"]:
        assert k in names
    steps = env.scenario["episode_steps"]
    total = 0.0
    min_flux = []
    for t in range(steps):
        _, r, term, trunc, info = env.step(np.array([0.7], np.float32))
        total += r
        min_flux.append(info["min_flux"])
        assert set(names) <= set(info)
        assert trunc == (t == steps - 1)
        assert ("episode" in info) == trunc
    ep = info["episode"]
    assert set(wavebreak.summary_names()) == set(ep)
    assert ep["length"] == steps
    assert ep["episode_return"] == pytest.approx(total, rel=1e-12)
    assert ep["min_flux"] == pytest.approx(np.mean(min_flux), rel=1e-12)
    # The reward is r = w1 Phi + w2 V_ego - w3 Dev of the step's metrics, Dev the scenario's
    # `[control] deviation` (default: the speed std across vehicles; shockwave sets no delay or
    # fuel weight).
    w = env.scenario["reward_weights"]
    dev = info["speed_tv"] if env.scenario.get("deviation") == "tv" else info["speed_std"]
    assert r == pytest.approx(w[0] * info["min_flux"] + w[1] * info["ego_speed"] - w[2] * dev, rel=1e-12)


def test_stepping_after_the_end_raises_reset_needed():
    env = wavebreak.make("shockwave")
    env.reset(seed=0)
    for _ in range(env.scenario["episode_steps"]):
        env.step([1.0])
    with pytest.raises(wavebreak.ResetNeeded, match="call reset"):
        env.step([1.0])
    assert issubclass(wavebreak.ResetNeeded, RuntimeError)
    env.reset(seed=0)
    env.step([1.0])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_actions_raise_value_error_and_do_not_move(bad):
    env = wavebreak.make("shockwave")
    env.reset(seed=5)
    before = env.density()
    with pytest.raises(ValueError, match="not finite"):
        env.step(np.array([bad], np.float32))
    assert np.array_equal(env.density(), before)
    assert env.steps_taken == 0


def test_wrong_action_shape_is_a_value_error():
    env = wavebreak.make("shockwave")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"expected \(1,\)"):
        env.step(np.zeros(3, np.float32))


def test_out_of_range_actions_are_clamped():
    a, b = wavebreak.make("shockwave"), wavebreak.make("shockwave")
    a.reset(seed=2)
    b.reset(seed=2)
    for _ in range(5):
        oa, *_ = a.step([1.7])
        ob, *_ = b.step([1.0])
    assert np.array_equal(oa, ob)


def test_render_is_the_time_space_diagram():
    env = wavebreak.make("shockwave", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    assert first.shape == (520, 900, 3) and first.dtype == np.uint8
    for _ in range(env.scenario["episode_steps"]):
        env.step([0.3])
    img = env.render()
    assert img.shape == (520, 900, 3) and img.dtype == np.uint8
    assert not np.array_equal(img, first)
    # A heatmap, not a blank canvas: many distinct colours.
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50
    assert wavebreak.make("shockwave").render() is None


def test_overrides_change_the_scenario_and_are_validated():
    env = wavebreak.make("shockwave", reward_weights=[1, 0, 0], time={"horizon": 0.9})
    assert env.scenario["reward_weights"] == [1.0, 0.0, 0.0]
    assert env.scenario["episode_steps"] == 20
    with pytest.raises(wavebreak.ScenarioError) as e:
        wavebreak.make("shockwave", road={"cells": -3})
    msg = str(e.value)
    assert "road.cells" in msg and "-3" in msg and "expected" in msg


def test_scenario_as_path_and_as_toml_text(tmp_path):
    text = (wavebreak.make("ring").scenario["toml"])
    p = tmp_path / "my-ring.toml"
    p.write_text(text)
    by_name, by_path, by_text = wavebreak.make("ring"), wavebreak.make(str(p)), wavebreak.make(text)
    obs = [e.reset(seed=4)[0] for e in (by_name, by_path, by_text)]
    assert np.array_equal(obs[0], obs[1]) and np.array_equal(obs[0], obs[2])
    assert by_path.scenario["origin"] == str(p)


def test_seeding():
    env = wavebreak.make("shockwave", seed=11)
    o1, i1 = env.reset()
    assert i1["seed"] == 11
    o2, _ = env.reset(seed=11)
    assert np.array_equal(o1, o2)
    o3, i3 = env.reset()
    assert i3["seed"] != 11


def test_instruction_sets_are_reported_and_capped_by_the_environment():
    import subprocess
    import sys

    current, available = wavebreak.instruction_sets()
    assert available[0] == "baseline"
    assert current in available
    assert set(available) <= {"baseline", "avx2", "avx512"}
    code = "import wavebreak; print(wavebreak.instruction_sets()[0])"
    for isa in available:
        out = subprocess.run(
            [sys.executable, "-c", code],
            env={**__import__("os").environ, "WAVEBREAK_SIMD": isa},
            capture_output=True,
            text=True,
            check=True,
        )
        assert out.stdout.strip() == isa
    # The same episode under the narrowest and the widest set: the same observations.
    code = (
        "import wavebreak, numpy as np; e = wavebreak.make('ring-stopgo'); o, _ = e.reset(seed=3);"
        "r = [e.step(np.array([0.55], dtype=np.float32))[1] for _ in range(5)];"
        "print(repr(o.tolist()), repr(r))"
    )
    outs = {
        isa: subprocess.run(
            [sys.executable, "-c", code],
            env={**__import__("os").environ, "WAVEBREAK_SIMD": isa},
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        for isa in (available[0], available[-1])
    }
    assert outs[available[0]] == outs[available[-1]] and outs[available[0]]
