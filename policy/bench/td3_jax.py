#!/usr/bin/env python3
"""The TD3 update of `advice bench learn`, in JAX, for a side-by-side throughput number.

The same update as `td3_torch.py` (and `advice_policy::td3::Td3::update` with the benchmark's
settings), written the way CleanRL's `td3_continuous_action_jax.py` writes it: pure functions
of parameter pytrees, one `jax.jit`-compiled critic step and one jit-compiled actor step (with
the polyak update of the targets), Adam (lr 3e-4, as optax.adam computes it), batches sampled
on the host and handed to the compiled functions. MLPs with ReLU and a tanh actor, running
mean/std input normalisation, target policy smoothing (noise 0.2, clip 0.5), clipped double Q,
policy delay 2, polyak tau 0.005. With shaping: a potential Phi = D(s, a) (an MLP of the same
widths) adds gamma * Phi(s', a') - Phi(s, a) to the reward and Phi(s, pi(s)) to the actor
objective, whose batch also holds batch/2 demonstration states. The flow-shaped variant takes
as Phi the bounded log density (k = 5) of a masked autoregressive flow of 4 MADE blocks as wide
as the widest layer, as `td3_torch.py` and `advice_policy::flow::FlowPotential` do.

    advice bench learn --jax PYTHON   # runs this script after the burn and PyTorch numbers
    PYTHON policy/bench/td3_jax.py --hidden 256,256 --updates 100
"""

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np


def init_mlp(key, sizes):
    params = []
    for i in range(len(sizes) - 1):
        key, kw, kb = jax.random.split(key, 3)
        bound = 1.0 / np.sqrt(sizes[i])
        w = jax.random.uniform(kw, (sizes[i], sizes[i + 1]), minval=-bound, maxval=bound)
        b = jax.random.uniform(kb, (sizes[i + 1],), minval=-bound, maxval=bound)
        params.append((w, b))
    return params


def mlp(params, x):
    for w, b in params[:-1]:
        x = jax.nn.relu(x @ w + b)
    w, b = params[-1]
    return x @ w + b


def made_masks(d, h):
    degrees_in = np.arange(1, d + 1)
    degrees_hidden = np.arange(h) % max(d - 1, 1) + 1
    m1 = (degrees_hidden[None, :] >= degrees_in[:, None]).astype(np.float32)
    m2 = (degrees_hidden[None, :] >= degrees_hidden[:, None]).astype(np.float32)
    out = (degrees_in[None, :] > degrees_hidden[:, None]).astype(np.float32)
    return m1, m2, out


def init_maf(key, d, h, blocks=4):
    keys = jax.random.split(key, blocks)
    layers = [init_mlp(k, [d, h, h, d]) + init_mlp(jax.random.fold_in(k, 1), [h, d]) for k in keys]
    return layers, tuple(jnp.asarray(m) for m in made_masks(d, h))


def maf_phi(params, x, scale=3.0, k=5.0):
    blocks, (m1, m2, out) = params
    d = x.shape[1]
    v, log_det = x, jnp.zeros((x.shape[0], 1))
    for i, ((w1, b1), (w2, b2), (wm, bm), (wa, ba)) in enumerate(blocks):
        if i > 0:
            v = v[:, ::-1]
        h1 = jax.nn.relu(v @ (w1 * m1) + b1)
        h2 = jax.nn.relu(h1 @ (w2 * m2) + b2)
        mu = h2 @ (wm * out) + bm
        alpha = jnp.clip(h2 @ (wa * out) + ba, -30.0, 30.0)
        v = jnp.clip((v - mu) * jnp.exp(-alpha), -1e3, 1e3)
        log_det = log_det - alpha.sum(1, keepdims=True)
    lp = -0.5 * (v**2).sum(1, keepdims=True) - 0.5 * d * np.log(2 * np.pi) + log_det
    return scale * (jnp.logaddexp(lp, -k) + k) / k


def adam_init(params):
    zeros = jax.tree_util.tree_map(jnp.zeros_like, params)
    return (zeros, zeros, jnp.zeros((), jnp.int32))


def adam_step(params, grads, state, lr=3e-4, b1=0.9, b2=0.999, eps=1e-8):
    m, v, t = state
    t = t + 1
    m = jax.tree_util.tree_map(lambda m, g: b1 * m + (1 - b1) * g, m, grads)
    v = jax.tree_util.tree_map(lambda v, g: b2 * v + (1 - b2) * g * g, v, grads)
    mc, vc = 1 - b1**t, 1 - b2**t
    params = jax.tree_util.tree_map(
        lambda p, m, v: p - lr * (m / mc) / (jnp.sqrt(v / vc) + eps), params, m, v
    )
    return params, (m, v, t)


def make_steps(potential, gamma=0.99, tau=0.005):
    shaped = potential is not None

    def critic_step(state, key, obs, action, reward, next_obs, done, phi):
        actor_t, q_t, q, q_opt, mean, std = (
            state["actor_t"], state["q_t"], state["q"], state["q_opt"], state["mean"], state["std"]
        )
        o, n = (obs - mean) / std, (next_obs - mean) / std
        noise = jnp.clip(0.2 * jax.random.normal(key, action.shape), -0.5, 0.5)
        a2 = jnp.clip(jnp.tanh(mlp(actor_t, n)) + noise, -1.0, 1.0)
        r = reward
        if shaped:
            shaping = gamma * potential(phi, jnp.concatenate([next_obs, a2], 1)) - potential(
                phi, jnp.concatenate([obs, action], 1)
            )
            r = r + shaping * (1 - done)
        na = jnp.concatenate([n, a2], 1)
        y = r + gamma * jnp.minimum(mlp(q_t[0], na), mlp(q_t[1], na))
        y = jax.lax.stop_gradient(y)
        sa = jnp.concatenate([o, action], 1)

        def loss(q):
            return ((mlp(q[0], sa) - y) ** 2).mean() + ((mlp(q[1], sa) - y) ** 2).mean()

        value, grads = jax.value_and_grad(loss)(q)
        q, q_opt = adam_step(q, grads, q_opt)
        return {**state, "q": q, "q_opt": q_opt}, value

    def actor_step(state, raw, phi):
        mean, std = state["mean"], state["std"]
        s = (raw - mean) / std

        def loss(actor):
            pi = jnp.tanh(mlp(actor, s))
            objective = mlp(state["q"][0], jnp.concatenate([s, pi], 1))
            if shaped:
                objective = objective + potential(phi, jnp.concatenate([raw, pi], 1))
            return -objective.mean()

        value, grads = jax.value_and_grad(loss)(state["actor"])
        actor, actor_opt = adam_step(state["actor"], grads, state["actor_opt"])
        polyak = lambda t, s: jax.tree_util.tree_map(lambda t, s: (1 - tau) * t + tau * s, t, s)
        return {
            **state,
            "actor": actor,
            "actor_opt": actor_opt,
            "actor_t": polyak(state["actor_t"], actor),
            "q_t": polyak(state["q_t"], state["q"]),
        }, value

    return jax.jit(critic_step), jax.jit(actor_step)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--hidden", default="256,256")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--obs", type=int, default=30)
    p.add_argument("--act", type=int, default=4)
    p.add_argument("--updates", type=int, default=100)
    args = p.parse_args()
    hidden = [int(h) for h in args.hidden.split(",")]
    rng = np.random.default_rng(1)
    size = 10_000
    obs = rng.standard_normal((size, args.obs), dtype=np.float32)
    act = rng.uniform(-1, 1, (size, args.act)).astype(np.float32)
    nxt = rng.standard_normal((size, args.obs), dtype=np.float32)
    done = (np.arange(size) % 40 == 39).astype(np.float32)[:, None]
    rew = -np.ones((size, 1), np.float32)
    demo = rng.standard_normal((1000, args.obs), dtype=np.float32)
    key = jax.random.PRNGKey(1)
    key, kphi = jax.random.split(key)
    gan = init_mlp(kphi, [args.obs + args.act, *hidden, 1])
    flow = init_maf(jax.random.fold_in(kphi, 2), args.obs + args.act, max(hidden))
    threads = os.cpu_count()
    print(
        f"JAX {jax.__version__} ({jax.default_backend()}), TD3 update, hidden {hidden}, "
        f"batch {args.batch}, obs {args.obs}, act {args.act}, {threads} core(s), jit"
    )
    for variant in ("none", "gan", "flow"):
        potential, phi = {"none": (None, None), "gan": (mlp, gan), "flow": (maf_phi, flow)}[variant]
        shaped = potential is not None
        keys = jax.random.split(key, 4)
        actor = init_mlp(keys[0], [args.obs, *hidden, args.act])
        q = (
            init_mlp(keys[1], [args.obs + args.act, *hidden, 1]),
            init_mlp(keys[2], [args.obs + args.act, *hidden, 1]),
        )
        state = {
            "actor": actor,
            "actor_t": actor,
            "q": q,
            "q_t": q,
            "actor_opt": adam_init(actor),
            "q_opt": adam_init(q),
            "mean": jnp.zeros(args.obs),
            "std": jnp.ones(args.obs),
        }
        critic_step, actor_step = make_steps(potential)
        noise_key = keys[3]
        updates = 0

        def step(state, noise_key, updates):
            i = rng.integers(0, size, args.batch)
            noise_key, k = jax.random.split(noise_key)
            state, _ = critic_step(state, k, obs[i], act[i], rew[i], nxt[i], done[i], phi)
            updates += 1
            if updates % 2 == 0:
                raw = obs[i]
                if shaped:
                    raw = np.concatenate([raw, demo[rng.integers(0, 1000, args.batch // 2)]], 0)
                state, _ = actor_step(state, raw, phi)
            return state, noise_key, updates

        for _ in range(10):
            state, noise_key, updates = step(state, noise_key, updates)
        jax.block_until_ready(state)
        start = time.perf_counter()
        for _ in range(args.updates):
            state, noise_key, updates = step(state, noise_key, updates)
        jax.block_until_ready(state)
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
