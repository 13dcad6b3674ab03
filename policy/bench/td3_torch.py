#!/usr/bin/env python3
"""The TD3 update of `advice bench learn`, in PyTorch, for a side-by-side throughput number.

The same update as `advice_policy::td3::Td3::update` with the benchmark's settings: MLPs with
ReLU and a tanh actor, Adam (lr 3e-4), running mean/std input normalisation, target policy
smoothing (noise 0.2, clip 0.5), clipped double Q, policy delay 2, polyak tau 0.005, uniform
replay of 10 000 random transitions. With shaping: a potential Phi = D(s, a) (an MLP of the
same widths, as the untrained GAN critic of the Rust benchmark) adds gamma * Phi(s', a') -
Phi(s, a) to the reward and Phi(s, pi(s)) to the actor objective, whose batch also holds
batch/2 demonstration states. The flow-shaped variant takes as Phi the bounded log density
(k = 5) of a masked autoregressive flow of 4 MADE blocks as wide as the widest layer (two
masked hidden layers, mu and alpha heads, the order reversed between blocks), as
`advice_policy::flow::FlowPotential`.

    advice bench learn --torch PYTHON   # runs this script right after the burn numbers
    PYTHON policy/bench/td3_torch.py --hidden 256,256 --updates 100
"""

import argparse
import math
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


def made_masks(d, h):
    degrees_in = torch.arange(1, d + 1)
    degrees_hidden = torch.arange(h) % max(d - 1, 1) + 1
    m1 = (degrees_hidden[None, :] >= degrees_in[:, None]).float()
    m2 = (degrees_hidden[None, :] >= degrees_hidden[:, None]).float()
    out = (degrees_in[None, :] > degrees_hidden[:, None]).float()
    # nn.Linear keeps its weight as [out, in].
    return m1.T, m2.T, out.T


class Maf(nn.Module):
    def __init__(self, d, h, blocks=4):
        super().__init__()
        self.d = d
        self.blocks = nn.ModuleList(
            nn.ModuleList([nn.Linear(d, h), nn.Linear(h, h), nn.Linear(h, d), nn.Linear(h, d)])
            for _ in range(blocks)
        )
        for name, m in zip(("m1", "m2", "out"), made_masks(d, h)):
            self.register_buffer(name, m)

    def log_prob(self, z):
        v, log_det = z, torch.zeros(z.shape[0], 1)
        masks = (self.m1, self.m2, self.out, self.out)
        for k, layers in enumerate(self.blocks):
            if k > 0:
                v = v.flip(1)
            w = [layer.weight * m for layer, m in zip(layers, masks)]
            h1 = torch.relu(nn.functional.linear(v, w[0], layers[0].bias))
            h2 = torch.relu(nn.functional.linear(h1, w[1], layers[1].bias))
            mu = nn.functional.linear(h2, w[2], layers[2].bias)
            alpha = nn.functional.linear(h2, w[3], layers[3].bias).clamp(-30.0, 30.0)
            v = ((v - mu) * torch.exp(-alpha)).clamp(-1e3, 1e3)
            log_det = log_det - alpha.sum(1, keepdim=True)
        log_normal = -0.5 * (v**2).sum(1, keepdim=True) - 0.5 * self.d * math.log(2 * math.pi)
        return log_normal + log_det

    def forward(self, x, scale=3.0, k=5.0):
        lp = self.log_prob(x)
        return scale * (torch.logaddexp(lp, torch.full_like(lp, -k)) + k) / k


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
    flow = Maf(args.obs + args.act, max(hidden))
    flow.requires_grad_(False)
    print(
        f"PyTorch {torch.__version__}, TD3 update, hidden {hidden}, batch {args.batch}, "
        f"obs {args.obs}, act {args.act}, {torch.get_num_threads()} thread(s)"
    )
    for variant in ("none", "gan", "flow"):
        td3 = Td3(args.obs, args.act, hidden)
        phi = {"none": None, "gan": phi_net, "flow": flow}[variant]
        shaped = phi is not None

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
        label = {
            "none": "without shaping",
            "gan": "with the potential and demo states",
            "flow": "flow-shaped update",
        }[variant]
        detail = f", 4 MADE blocks of {max(hidden)}" if variant == "flow" else ""
        print(f"  {label}: {rate:.1f} updates/s ({1e3 / rate:.2f} ms each{detail})")


if __name__ == "__main__":
    main()
