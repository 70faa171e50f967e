"""wavebreak.make_parallel: the AVs of an open road as PettingZoo agents that appear and leave."""

from __future__ import annotations

import numpy as np
import pytest

import wavebreak

pettingzoo = pytest.importorskip("pettingzoo")
from pettingzoo.test import parallel_api_test  # noqa: E402

# A short open ARZ road with AVs arriving at 20% of the admitted vehicles, the agent
# observation and a short horizon: agents enter and leave within a few steps.
SMALL = """
name = "agents-small"
[road]
length = 2.0
cells = 80
boundary = "open"
[model]
kind = "arz"
exit = "free"
[initial]
segments = [ { from = 0.0, to = 2.0, rho = 0.3 } ]
[time]
horizon = 8.0
cfl = 0.9
[control]
interval = 0.5
observation = "agent"
ahead = 0.5
behind = 0.25
bins = 4
[inflow]
points = [ { t = 0.0, flux = 0.25 } ]
av_share = 0.2
max_avs = 40
"""


# parallel_api_test sends uniformly random actions: on this crowded road (20% AVs on 80 cells)
# many slow AVs close together, which once blew the AV cut cells up (fixed; sim/tests/agents.rs
# holds the regression). SPARSE is the same road at 5%.
SPARSE = SMALL.replace("av_share = 0.2", "av_share = 0.05")

# The per-AV window of the road-observed built-ins, as `learner eval` reads them
# (run::eval::agent_baselines::BASELINE_WINDOW).
AGENT_WINDOW = {"observation": "agent", "ahead": 1.0, "behind": 0.5, "bins": 10}

VARIANTS = [
    "highway-waves",
    "highway-waves-2",
    "highway-waves-10",
    "highway-waves-2-single",
    "highway-waves-5-single",
    "highway-waves-10-single",
    "highway-waves-smooth",
]


def _seeded(env, seed):
    env.action_space(env.possible_agents[0]).seed(seed)
    return env


def test_parallel_api_test_passes_on_the_small_road():
    parallel_api_test(_seeded(wavebreak.make_parallel(SPARSE, seed=3), 3), num_cycles=100)


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5])
def test_parallel_api_test_passes_on_the_crowded_road_under_random_actions(seed):
    parallel_api_test(_seeded(wavebreak.make_parallel(SMALL, seed=seed), seed), num_cycles=100)


@pytest.mark.parametrize("name", ["highway-waves-agents"])
def test_parallel_api_test_passes_on_the_built_in(name):
    parallel_api_test(_seeded(wavebreak.make_parallel(name, seed=1), 1), num_cycles=6)


@pytest.mark.parametrize("name", VARIANTS)
def test_parallel_api_test_passes_on_every_highway_waves_variant(name):
    env = wavebreak.make_parallel(name, seed=1, control=AGENT_WINDOW)
    parallel_api_test(_seeded(env, 1), num_cycles=4)


def test_agents_appear_and_leave_with_stable_names_and_shapes():
    env = wavebreak.make_parallel(SMALL)
    obs, infos = env.reset(seed=5)
    d = env.observation_space(env.possible_agents[0]).shape[0]
    seen, left = set(env.agents), set()
    for _ in range(16):
        assert all(o.shape == (d,) and o.dtype == np.float32 for o in obs.values())
        assert all(np.all((o >= 0) & (o <= 1)) for o in obs.values())
        before = list(env.agents)
        obs, rew, term, trunc, infos = env.step({a: np.array([0.8], np.float32) for a in before})
        assert set(before) <= set(rew) and set(rew) == set(term) == set(trunc)
        for a in before:
            if term[a]:
                left.add(a)
                assert a not in env.agents, "a terminated agent is gone"
        assert not (set(env.agents) & left), "no agent comes back"
        new = set(env.agents) - set(before)
        assert new <= set(obs), "a new agent has its first observation"
        seen |= set(env.agents)
        if not env.agents and all(trunc.values()):
            break
    assert left, "some AV passed the exit"
    assert len(seen) > len(left), "AVs arrived"
    assert set(seen) <= set(env.possible_agents)


def test_the_same_seed_gives_the_same_agent_episode():
    def run(seed):
        env = wavebreak.make_parallel(SMALL)
        obs, _ = env.reset(seed=seed)
        trace = []
        for _ in range(10):
            acts = {a: np.array([0.7], np.float32) for a in env.agents}
            obs, rew, term, trunc, _ = env.step(acts)
            trace.append((sorted(rew.items()), sorted((a, o.tobytes()) for a, o in obs.items())))
        return trace

    assert run(11) == run(11)
    assert run(11) != run(12)


def test_a_road_observation_scenario_is_refused_naming_the_field():
    with pytest.raises(wavebreak.ScenarioError, match="control.observation"):
        wavebreak.make_parallel("shockwave")


def test_a_bad_action_shape_names_the_agent():
    env = wavebreak.make_parallel(SMALL)
    env.reset(seed=1)
    for _ in range(16):  # the first AVs arrive within a few steps
        if env.agents:
            break
        env.step({})
    assert env.agents, "AVs arrived"
    with pytest.raises(ValueError, match=env.agents[0]):
        env.step({env.agents[0]: np.array([0.5, 0.5], np.float32)})
