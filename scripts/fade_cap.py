#!/usr/bin/env python3
"""Which finished runs a cap on the fade (`learn.td3.fade_evidence = N`) would change.

With the cap, the critic's weight is `w = min(w_fade, seen / N)`, `seen` the rewarded
transitions of the learner's own actors so far. The learner notes an episode's transitions
before the updates that follow it, and `w` only grows within those updates, so a run is
unchanged by the cap, bit for bit, when at the end of every training episode the rewarded
transitions up to it are at least `N` times the weight logged after its updates
(`charts/critic_weight` in `learn.jsonl`). With the sparse reward (0 in the hole, -1
otherwise) an episode's rewarded transitions are its steps plus its return.

    python scripts/fade_cap.py --evidence 50 STUDY_DIR [STUDY_DIR ...]

Prints, per run (`METHOD/seedS` under each folder), `unchanged` or the first episode at which
the cap binds, with the count and the weight there. Stdlib only (Python 3.11's tomllib).
"""
import argparse
import glob
import json
import os
import tomllib


def first_binding(run, evidence):
    """None if the cap never binds in `run`, else (episode, rewarded, weight) where it first does."""
    with open(os.path.join(run, "config.toml"), "rb") as f:
        task = tomllib.load(f)["task"]
    if task.get("reward") != "sparse":
        raise SystemExit(f"{run}: reward {task.get('reward')!r}: the count from returns needs the sparse one")
    steps = task["episode_steps"]
    seen = 0
    with open(os.path.join(run, "learn.jsonl")) as f:
        for line in f:
            row = json.loads(line)
            if "episode" not in row:
                continue
            seen += round(steps + row["charts/return"])
            w = row["charts/critic_weight"]
            if w > 0 and seen < evidence * w:
                return row["episode"], seen, w
    return None


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--evidence", type=float, required=True, help="the cap's N")
    ap.add_argument("studies", nargs="+", help="study output folders (`advice experiment --out`)")
    args = ap.parse_args()
    changed = unchanged = 0
    for study in args.studies:
        for learn in sorted(glob.glob(os.path.join(study, "*", "seed*", "learn.jsonl"))):
            run = os.path.dirname(learn)
            name = os.path.relpath(run, study)
            hit = first_binding(run, args.evidence)
            if hit is None:
                unchanged += 1
                print(f"{name}: unchanged")
            else:
                changed += 1
                print(f"{name}: binds at episode {hit[0]} ({hit[1]} rewarded, w {hit[2]:.3f})")
    print(f"{unchanged} unchanged, {changed} changed")


if __name__ == "__main__":
    main()
