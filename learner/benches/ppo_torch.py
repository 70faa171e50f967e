"""PyTorch reference for benches/ppo.rs: the same shapes, CleanRL's update, one thread.

Not run by tests. Usage: python3 learner/benches/ppo_torch.py
Batch 4096 (64 envs x 64 steps), obs 52, act 1, actor/critic 64x64 tanh, 10 epochs x 32 minibatches,
clipped surrogate + clipped value loss, grad-norm clip 0.5, Adam(eps=1e-5); inference for 64 envs.
"""
import time

import numpy as np
import torch
import torch.nn as nn

torch.set_num_threads(1)
torch.manual_seed(0)
OBS, ACT, N, EPOCHS, MB = 52, 1, 4096, 10, 32


def layer(i, o, std=np.sqrt(2)):
    m = nn.Linear(i, o)
    nn.init.orthogonal_(m.weight, std)
    nn.init.constant_(m.bias, 0.0)
    return m


class Agent(nn.Module):
    def __init__(self):
        super().__init__()
        self.critic = nn.Sequential(layer(OBS, 64), nn.Tanh(), layer(64, 64), nn.Tanh(), layer(64, 1, 1.0))
        self.actor_mean = nn.Sequential(layer(OBS, 64), nn.Tanh(), layer(64, 64), nn.Tanh(), layer(64, ACT, 0.01))
        self.actor_logstd = nn.Parameter(torch.zeros(1, ACT))

    def get(self, x, action):
        mean = self.actor_mean(x)
        std = torch.exp(self.actor_logstd.expand_as(mean))
        dist = torch.distributions.Normal(mean, std)
        return dist.log_prob(action).sum(1), dist.entropy().sum(1), self.critic(x).squeeze(1)


agent = Agent()
opt = torch.optim.Adam(agent.parameters(), lr=3e-4, eps=1e-5)
obs = torch.rand(N, OBS)
actions = torch.randn(N, ACT) * 0.3 + 0.7
with torch.no_grad():
    logprobs, _, values = agent.get(obs, actions)
advantages = torch.randn(N)
returns = values + advantages


def update():
    inds = np.arange(N)
    mb = N // MB
    for _ in range(EPOCHS):
        np.random.shuffle(inds)
        for s in range(0, N, mb):
            i = inds[s:s + mb]
            newlogprob, entropy, newvalue = agent.get(obs[i], actions[i])
            logratio = newlogprob - logprobs[i]
            ratio = logratio.exp()
            with torch.no_grad():
                approx_kl = ((ratio - 1) - logratio).mean()
                clipfrac = ((ratio - 1.0).abs() > 0.2).float().mean()
            adv = advantages[i]
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
            pg_loss = torch.max(-adv * ratio, -adv * torch.clamp(ratio, 0.8, 1.2)).mean()
            v_unclipped = (newvalue - returns[i]) ** 2
            v_clipped = values[i] + torch.clamp(newvalue - values[i], -0.2, 0.2)
            v_loss = 0.5 * torch.max(v_unclipped, (v_clipped - returns[i]) ** 2).mean()
            loss = pg_loss - 0.0 * entropy.mean() + 0.5 * v_loss
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(agent.parameters(), 0.5)
            opt.step()
            _ = (approx_kl.item(), clipfrac.item())


update()
times = []
for _ in range(5):
    t = time.perf_counter()
    update()
    times.append(time.perf_counter() - t)
times.sort()
med = times[2]
print(f"torch {torch.__version__} ppo_update batch 4096: median {med * 1e3:.1f} ms/update, {N / med:.0f} samples/s, "
      f"{med / (EPOCHS * MB) * 1e6:.0f} us per minibatch step")

x = torch.rand(64, OBS)
with torch.no_grad():
    for _ in range(100):
        m = agent.actor_mean(x)
        a = m + torch.exp(agent.actor_logstd) * torch.randn_like(m)
        agent.critic(x)
    iters = 5000
    t = time.perf_counter()
    for _ in range(iters):
        m = agent.actor_mean(x)
        a = m + torch.exp(agent.actor_logstd) * torch.randn_like(m)
        lp = torch.distributions.Normal(m, torch.exp(agent.actor_logstd)).log_prob(a).sum(1)
        v = agent.critic(x)
    per = (time.perf_counter() - t) / iters
print(f"torch policy_act 64 envs: {per * 1e6:.1f} us per call, {64 / per:.0f} env-steps/s")
