#!/usr/bin/env python3
"""The control loop's tick jitter with and without a companion, measured in interleaved rounds.

On a shared machine the loop's p99 moves between runs by more than a companion (a live viewer,
a stalled viewer) moves it, so one run per mode says little. This runs `advice control` on the
wall clock (peg2d, the scripted expert acting, log on) once per mode in each of --rounds
rounds, one mode after another, and reports each run's p99 and the median of its per-second
p99s (the log's `/control/timing` windows, the first two seconds left out), then the median
over rounds of the paired differences (mode minus `none`), with the host's steal time during
each run (`/proc/stat`: time the hypervisor ran other guests while this machine's CPUs had
work), which moves a virtual machine's loop more than anything the loop does. Stdlib only; the viewer runs with
--python, which needs `websockets` and `protobuf` (tests/python/requirements.txt).

  scripts/paired_jitter.py --advice target/release/advice --python .venv/bin/python \\
      --rounds 5 --seconds 30 --out runs/live-jitter [--set realtime.cpu=1]

Modes: none (no live view), viewer (`log.live` and tests/python/live_client.py reading
/robot/state, /tf and /control/command), stalled (the same viewer subscribed, then not reading),
killed (the viewer SIGKILLed a third of the way in).
Writes OUT/results.json and prints a markdown table.
"""
import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
CLIENT = os.path.join(HERE, "..", "tests", "python", "live_client.py")
TOPICS = ["/robot/state", "/tf", "/control/command"]


def steal_ms():
    """Steal time of all CPUs since boot (ms): the hypervisor running other guests."""
    with open("/proc/stat") as f:
        fields = f.readline().split()
    return int(fields[8]) * 1000 // os.sysconf("SC_CLK_TCK")


def run_once(args, mode, folder, port):
    os.makedirs(folder, exist_ok=True)
    cmd = [
        args.advice, "control", "--task", "peg2d",
        "--set", 'control.clock="wall"',
        "--set", 'control.initial_policy="expert"',
        "--set", f"control.duration={args.seconds}",
        "--set", "realtime.fifo_priority=80",
        "--set", "realtime.lock_memory=true",
        "--set", f'control.log_dir="{folder}/log"',
        "--set", f'control.eval_file="{folder}/eval.jsonl"',
        "--set", f'control.run="jitter-{os.getpid()}"',
    ]
    for kv in args.set:
        cmd += ["--set", kv]
    if mode != "none":
        cmd += ["--set", f'log.live="127.0.0.1:{port}"']
    out = open(os.path.join(folder, "control.txt"), "w")
    steal_before = steal_ms()
    control = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)
    viewer = None
    if mode != "none":
        time.sleep(2.0)
        view = args.seconds - 3
        extra = ["--stall", str(view), "--seconds", "1"] if mode == "stalled" else ["--seconds", str(view)]
        viewer = subprocess.Popen(
            [args.python, CLIENT, f"ws://127.0.0.1:{port}", "--topics", *TOPICS, *extra],
            stdout=open(os.path.join(folder, "viewer.json"), "w"),
            stderr=subprocess.STDOUT,
        )
    if mode == "killed":
        time.sleep(args.seconds / 3)
        viewer.kill()  # SIGKILL: the server finds a dead socket mid-stream
    rc = control.wait()
    steal = steal_ms() - steal_before
    if viewer is not None:
        try:
            viewer.wait(timeout=30)
        except subprocess.TimeoutExpired:
            viewer.kill()
    out.close()
    text = open(os.path.join(folder, "control.txt")).read()
    summary = next((json.loads(l[len("summary: "):]) for l in text.splitlines() if l.startswith("summary: ")), None)
    if rc != 0 or summary is None:
        sys.exit(f"advice control failed ({rc}) in {folder}; see control.txt")
    timing = os.path.join(folder, "timing.csv")
    subprocess.run(
        [args.advice, "log", "export", os.path.join(folder, "log"), "--topic", "/control/timing", "--out", timing],
        check=True, stdout=subprocess.DEVNULL,
    )
    with open(timing) as f:
        rows = list(csv.DictReader(f))
    per_second = [float(r["window.jitter_p99_us"]) for r in rows[2:] if float(r.get("window.ticks", 0)) >= 1000]
    p50, p99, p999, peak = summary["jitter_us"]
    return {
        "mode": mode,
        "p50": p50, "p99": p99, "p999": p999, "max": peak,
        "missed": summary["missed_deadlines"],
        "dropped": summary["log_dropped"],
        "per_second_p99_median": statistics.median(per_second) if per_second else float("nan"),
        "steal_ms": steal,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--advice", required=True)
    ap.add_argument("--python", default=sys.executable, help="a Python with websockets and protobuf")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--seconds", type=int, default=30)
    ap.add_argument("--modes", default="none,viewer,stalled")
    ap.add_argument("--set", action="append", default=[], help="extra KEY=VALUE for advice control")
    ap.add_argument("--port", type=int, default=8791)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    modes = args.modes.split(",")
    if modes[0] != "none":
        sys.exit("--modes must start with none (the runs the others are paired with)")
    if os.path.exists(args.out) and os.listdir(args.out):
        sys.exit(f"{args.out} is not empty: pick another --out")
    runs = []
    for r in range(1, args.rounds + 1):
        for m in modes:
            res = run_once(args, m, os.path.join(args.out, f"r{r}-{m}"), args.port)
            res["round"] = r
            runs.append(res)
            print(json.dumps(res), file=sys.stderr, flush=True)
            json.dump({"args": vars(args), "runs": runs}, open(os.path.join(args.out, "results.json"), "w"), indent=1)
    print("| round | " + " | ".join(f"{m}: p50 / p99 / p99.9 / max us (missed), median per-second p99, steal ms" for m in modes) + " |")
    print("|---" * (len(modes) + 1) + "|")
    for r in range(1, args.rounds + 1):
        cells = []
        for m in modes:
            x = next(x for x in runs if x["round"] == r and x["mode"] == m)
            cells.append(f'{x["p50"]:.0f} / {x["p99"]:.0f} / {x["p999"]:.0f} / {x["max"]:.0f} ({x["missed"]}), {x["per_second_p99_median"]:.0f}, {x["steal_ms"]}')
        print(f"| {r} | " + " | ".join(cells) + " |")
    paired = {}
    for m in modes[1:]:
        d99, dsec = [], []
        for r in range(1, args.rounds + 1):
            a = next(x for x in runs if x["round"] == r and x["mode"] == "none")
            b = next(x for x in runs if x["round"] == r and x["mode"] == m)
            d99.append(b["p99"] - a["p99"])
            dsec.append(b["per_second_p99_median"] - a["per_second_p99_median"])
        paired[m] = {"p99": statistics.median(d99), "per_second_p99": statistics.median(dsec), "p99_pairs": d99, "per_second_pairs": dsec}
        print(f"\n{m} minus none, median over {args.rounds} rounds: p99 {paired[m]['p99']:+.0f} us, "
              f"median per-second p99 {paired[m]['per_second_p99']:+.0f} us (pairs: p99 {d99}, per-second {dsec})")
    dropped = sum(x["dropped"] for x in runs)
    print(f"\nrecords dropped from the file log, all runs: {dropped}")
    json.dump({"args": vars(args), "runs": runs, "paired": paired, "dropped": dropped},
              open(os.path.join(args.out, "results.json"), "w"), indent=1)


if __name__ == "__main__":
    main()
