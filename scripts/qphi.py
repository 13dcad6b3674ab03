"""Q and Phi along the evaluation episodes of a finished peg-insertion run.

Reads a run folder of `advice train` (its `config.toml`, `log/control.mcap`, the learner's TD3
checkpoint and the GAN potential) and, for the episodes of one evaluation, prints per episode
its outcome, where the peg tip ended relative to the hole, and along the episode the values the
actor ascends: `Q1(s, pi(s))`, `Phi(s, pi(s))` and their sum. At each failing episode's last
state it also scans a grid of actions and prints the range and the maximiser of `Phi`, `Q1` and
`Q1 + Phi`, beside the action the policy takes there.

    python scripts/qphi.py RUN [--eval -1] [--grid 9] [--json]

Needs numpy, safetensors, mcap and mcap-protobuf-support (tests/python/requirements.txt).
The networks are evaluated in numpy from their safetensors files, independently of the Rust
code: ReLU MLPs with `[in, out]` weights, observations normalised as the learner does
(`clamp((x - mean) / std, -5, 5)`, std at least 1e-2)."""
import argparse
import json
import os
import tomllib

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from safetensors import safe_open

OBS_CLIP = 5.0


def load(path):
    tensors, meta = {}, {}
    with safe_open(path, "np") as f:
        meta = f.metadata() or {}
        for k in f.keys():
            tensors[k] = f.get_tensor(k).astype(np.float64)
    return tensors, meta


def mlp(tensors, prefix):
    layers, i = [], 0
    while f"{prefix}.layers.{i}.weight" in tensors:
        layers.append((tensors[f"{prefix}.layers.{i}.weight"], tensors[f"{prefix}.layers.{i}.bias"]))
        i += 1
    if not layers:
        raise SystemExit(f"no layers named {prefix}.layers.* in the checkpoint")

    def forward(x):
        for j, (w, b) in enumerate(layers):
            x = x @ w + b
            if j + 1 < len(layers):
                x = np.maximum(x, 0.0)
        return x

    return forward


def normaliser(mean, std):
    std = np.maximum(std, 1e-2)
    return lambda x: np.clip((x - mean) / std, -OBS_CLIP, OBS_CLIP)


class Td3:
    def __init__(self, path):
        t, meta = load(path)
        count = float(meta["norm_count"])
        std = np.sqrt(t["norm.m2"] / max(count, 1.0))
        self.norm = normaliser(t["norm.mean"], std)
        self.actor = mlp(t, "actor")
        self.q1 = mlp(t, "critic1")
        self.q2 = mlp(t, "critic2")

    def act(self, obs):
        return np.tanh(self.actor(self.norm(obs)))

    def q(self, obs, act):
        x = np.concatenate([self.norm(obs), act], axis=-1)
        return self.q1(x)[..., 0], self.q2(x)[..., 0]


class Gan:
    def __init__(self, path):
        t, meta = load(path)
        if meta.get("kind") != "gan":
            raise SystemExit(f"{path}: kind {meta.get('kind')!r}, this script reads GAN potentials")
        self.norm = normaliser(t["obs_mean"], t["obs_std"])
        self.critic = mlp(t, "critic")
        self.eta = float(meta["eta"])
        self.d_mean, self.d_std = float(meta["d_mean"]), float(meta["d_std"])
        self.floor = float(meta.get("floor", "0"))

    def phi(self, obs, act):
        x = np.concatenate([self.norm(obs), act], axis=-1)
        z = (self.critic(x)[..., 0] - self.d_mean) / self.d_std
        if self.floor > 0:
            z = np.logaddexp(z, -self.floor) + self.floor
        return self.eta * z


def quat_rotate(q, v):
    """Rotates v by the unit quaternion q = (x, y, z, w)."""
    x, y, z, w = q
    u = np.array([x, y, z])
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def episodes(run, config):
    """The log's evaluation rounds: [[(record, [obs per policy step]), ...], ...]."""
    task = config["task"]
    dt = config["sim"]["dt"]
    period = task["policy_period"]
    hole = np.array(task["peg"]["hole_top"])
    protrusion = task["peg"]["peg_protrusion"]
    speed = task["max_speed"]
    states, records, evals = {}, [], []
    logdir = os.path.join(run, "log")
    files = sorted(f for f in os.listdir(logdir) if f.startswith("control") and f.endswith(".mcap"))
    for name in files:
        with open(os.path.join(logdir, name), "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _, channel, _, m in reader.iter_decoded_messages(
                topics=["/robot/state", "/control/eval_episode", "/control/eval"]
            ):
                if channel.topic == "/robot/state":
                    tip = np.array(m.ee_position) + quat_rotate(
                        np.array(m.ee_orientation), np.array([0.0, 0.0, protrusion])
                    )
                    v = np.array(m.ee_velocity[:3]) / speed
                    states[m.tick] = np.concatenate([tip - hole, v])
                elif channel.topic == "/control/eval_episode":
                    records.append(m)
                else:
                    evals.append((m, records))
                    records = []
    rounds = []
    for ev, recs in evals:
        eps = []
        for r in recs:
            start = round(r.start / dt)
            obs = [states.get(start + k * period) for k in range(r.length + 1)]
            eps.append((r, obs))
        rounds.append((ev, eps))
    return rounds


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run")
    p.add_argument("--eval", type=int, default=-1, help="which evaluation (index, -1: the last)")
    p.add_argument("--grid", type=int, default=9, help="grid points per action axis")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    with open(os.path.join(a.run, "config.toml"), "rb") as f:
        config = tomllib.load(f)
    td3 = Td3(os.path.join(a.run, "learn.safetensors"))
    gan = Gan(os.path.join(a.run, "potential", "potential.safetensors"))
    rounds = episodes(a.run, config)
    peg = config["task"]["peg"]
    half = peg["peg_side"] / 2 + peg["clearance"]
    gamma = config["learn"]["td3"]["gamma"]

    def inside(o):
        return abs(o[0]) < half and abs(o[1]) < half and -o[2] > peg["peg_length"] / 2
    ev, eps = rounds[a.eval]
    out = {"train_episodes": ev.train_episodes, "success_rate": ev.success_rate, "episodes": []}
    axis = np.linspace(-1, 1, a.grid)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    for r, obs in eps:
        if any(o is None for o in obs[:-1]):
            continue
        o = np.array(obs[:-1])
        pi = td3.act(o)
        q1, q2 = td3.q(o, pi)
        ph = gan.phi(o, pi)
        # The discounted return that followed each step, the true Q of the policy there if
        # the episode ends in the hole (where every later reward is 0).
        rewards = [0.0 if inside(x) else -1.0 for x in obs[1:]]
        g, togo = 0.0, []
        for rew in reversed(rewards):
            g = rew + gamma * g
            togo.append(g)
        togo = np.array(togo[::-1])
        e = {
            "success": bool(r.success),
            "q_error_mean": round(float(np.mean(q1 + ph - togo)), 2) if inside(obs[-1]) else None,
            "return_to_go": [round(float(x), 2) for x in togo[::5]],
            "return": r.__getattribute__("return"),
            "end_tip_mm": [round(1000 * x, 1) for x in o[-1][:3]],
            "q1_pi": [round(float(x), 2) for x in q1[::5]],
            "phi_pi": [round(float(x), 2) for x in ph[::5]],
            "sum_pi": [round(float(x), 2) for x in (q1 + ph)[::5]],
        }
        s = np.repeat(o[-1:], len(grid), 0)
        gq1, _ = td3.q(s, grid)
        gph = gan.phi(s, grid)
        tot = gq1 + gph
        e["end"] = {
            "pi": [round(float(x), 2) for x in pi[-1]],
            "phi_range": [round(float(gph.min()), 2), round(float(gph.max()), 2)],
            "phi_argmax": grid[gph.argmax()].round(2).tolist(),
            "q1_range": [round(float(gq1.min()), 2), round(float(gq1.max()), 2)],
            "q1_argmax": grid[gq1.argmax()].round(2).tolist(),
            "sum_range": [round(float(tot.min()), 2), round(float(tot.max()), 2)],
            "sum_argmax": grid[tot.argmax()].round(2).tolist(),
            "sum_at_pi": round(float(td3.q(o[-1:], pi[-1:])[0][0] + gan.phi(o[-1:], pi[-1:])[0]), 2),
        }
        out["episodes"].append(e)
    errors = [e["q_error_mean"] for e in out["episodes"] if e["q_error_mean"] is not None]
    out["q_error_mean"] = round(float(np.mean(errors)), 2) if errors else None
    if a.json:
        print(json.dumps(out))
        return
    print(f"evaluation after {out['train_episodes']} training episodes: success {out['success_rate']}")
    print(f"Q1 + Phi minus the return that followed, mean over the episodes that end in the hole: {out['q_error_mean']}")
    for k, e in enumerate(out["episodes"]):
        print(f"episode {k}: success {e['success']}, return {e['return']}, tip at the end {e['end_tip_mm']} mm")
        print(f"  Q1(s,pi) every 5 steps {e['q1_pi']}")
        print(f"  Phi(s,pi)              {e['phi_pi']}")
        print(f"  sum                    {e['sum_pi']}")
        print(f"  return that followed   {e['return_to_go']}   (sum - it, mean: {e['q_error_mean']})")
        if not e["success"]:
            print(f"  at the end: {e['end']}")


if __name__ == "__main__":
    main()
