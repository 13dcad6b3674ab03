#!/usr/bin/env python3
"""The TD3 update of `advice bench learn`, in PyTorch, for a side-by-side throughput number.

The same update as `advice_policy::td3::Td3::update` with the benchmark's settings: MLPs with
ReLU and a tanh actor, Adam (lr 3e-4), running mean/std input normalisation, target policy
smoothing (noise 0.2, clip 0.5), clipped double Q, policy delay 2, polyak tau 0.005, uniform
replay of 10 000 random transitions. With shaping: a potential Phi = D(s, a) (an MLP of the
same widths, as the untrained GAN critic of the Rust benchmark) adds gamma * Phi(s', a') -
Phi(s, a) to the reward and Phi(s, pi(s)) to the actor objective, whose batch also holds
batch/2 demonstration states.

    advice bench learn --torch PYTHON   # runs this script right after the burn numbers
    PYTHON policy/bench/td3_torch.py --hidden 256,256 --updates 100
"""

import argparse
import time

import torch
from torch import nn


def mlp(sizes, out_act=None):
    layers = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    if out_act is not None:
        layers.append(out_act)
    return nn.Sequential(*layers)


class Td3:
    def __init__(self, obs_dim, act_dim, hidden, lr=3e-4):
        self.actor = mlp([obs_dim, *hidden, act_dim], nn.Tanh())
        self.q1 = mlp([obs_dim + act_dim, *hidden, 1])
        self.q2 = mlp([obs_dim + act_dim, *hidden, 1])
        self.actor_t = mlp([obs_dim, *hidden, act_dim], nn.Tanh())
        self.q1_t = mlp([obs_dim + act_dim, *hidden, 1])
        self.q2_t = mlp([obs_dim + act_dim, *hidden, 1])
        for t, s in ((self.actor_t, self.actor), (self.q1_t, self.q1), (self.q2_t, self.q2)):
            t.load_state_dict(s.state_dict())
            t.requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=lr)
        self.critic_opt = torch.optim.Adam([*self.q1.parameters(), *self.q2.parameters()], lr=lr)
        self.mean = torch.zeros(obs_dim)
        self.std = torch.ones(obs_dim)
        self.updates = 0

    def norm(self, x):
        return (x - self.mean) / self.std

    def update(self, obs, action, reward, next_obs, done, phi=None, demo_obs=None, gamma=0.99):
        o, n = self.norm(obs), self.norm(next_obs)
        with torch.no_grad():
            noise = (0.2 * torch.randn_like(action)).clamp(-0.5, 0.5)
            a2 = (self.actor_t(n) + noise).clamp(-1.0, 1.0)
            r = reward
            if phi is not None:
                r = r + (gamma * phi(torch.cat([next_obs, a2], 1)) - phi(torch.cat([obs, action], 1))) * (1 - done)
            q_next = torch.min(self.q1_t(torch.cat([n, a2], 1)), self.q2_t(torch.cat([n, a2], 1)))
            y = r + gamma * q_next
        sa = torch.cat([o, action], 1)
        loss = ((self.q1(sa) - y) ** 2).mean() + ((self.q2(sa) - y) ** 2).mean()
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_opt.step()
        self.updates += 1
        if self.updates % 2 == 0:
            raw = obs if demo_obs is None else torch.cat([obs, demo_obs], 0)
            s = self.norm(raw)
            pi = self.actor(s)
            objective = self.q1(torch.cat([s, pi], 1))
            if phi is not None:
                objective = objective + phi(torch.cat([raw, pi], 1))
            actor_loss = -objective.mean()
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_opt.step()
            with torch.no_grad():
                for t, s_ in ((self.actor_t, self.actor), (self.q1_t, self.q1), (self.q2_t, self.q2)):
                    for pt, ps in zip(t.parameters(), s_.parameters()):
                        pt.mul_(0.995).add_(ps, alpha=0.005)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--hidden", default="256,256")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--obs", type=int, default=30)
    p.add_argument("--act", type=int, default=4)
    p.add_argument("--updates", type=int, default=100)
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: all cores)")
    args = p.parse_args()
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    hidden = [int(h) for h in args.hidden.split(",")]
    torch.manual_seed(1)
    size = 10_000
    obs = torch.randn(size, args.obs)
    act = torch.rand(size, args.act) * 2 - 1
    nxt = torch.randn(size, args.obs)
    done = (torch.arange(size) % 40 == 39).float().unsqueeze(1)
    rew = -torch.ones(size, 1)
    demo = torch.randn(1000, args.obs)
    phi_net = mlp([args.obs + args.act, *hidden, 1])
    phi_net.requires_grad_(False)
    print(
        f"PyTorch {torch.__version__}, TD3 update, hidden {hidden}, batch {args.batch}, "
        f"obs {args.obs}, act {args.act}, {torch.get_num_threads()} thread(s)"
    )
    for shaped in (False, True):
        td3 = Td3(args.obs, args.act, hidden)
        phi = phi_net if shaped else None

        def step():
            i = torch.randint(0, size, (args.batch,))
            d = demo[torch.randint(0, 1000, (args.batch // 2,))] if shaped else None
            td3.update(obs[i], act[i], rew[i], nxt[i], done[i], phi, d)

        for _ in range(10):
            step()
        start = time.perf_counter()
        for _ in range(args.updates):
            step()
        rate = args.updates / (time.perf_counter() - start)
        label = "with the potential and demo states" if shaped else "without shaping"
        print(f"  {label}: {rate:.1f} updates/s ({1e3 / rate:.2f} ms each)")


if __name__ == "__main__":
    main()
