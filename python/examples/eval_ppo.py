#!/usr/bin/env python3
"""Evaluates a policy saved by train_ppo.py the way `rally eval` does, and prints its table.

    python python/examples/eval_ppo.py --model runs/ppo-coast/model.zip --runs 10 --seed 0

The definitions are rally's (eval/src/lib.rs, runner/src/figures.rs, records/src/eval.rs):
`--runs` runs on one game session seeded by `--seed`, each started where `--respawn` says
(default random-checkpoint, drawn by the seeded game) and ended by the game (a crash, the
finish, its time limit) or after `--max-steps` game frames (default 3000, not a crash).
Per run: distance = progress along the stage (0 for a car that went backwards), average
speed = time average of |speed|. Over the runs: mean distance per run and its (population)
standard deviation, mean speed weighted by each run's frames, hits per km = all hits over all
km driven (n/a when nothing was), crashes (stuck, wrong way, off road), finished runs and
exploration (share of the stage's 5 m segments any run drove over). The policy samples its
actions, as rally eval does by default (--greedy for the likeliest).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

from rally_gym import RallyEnv
from rally_gym.launcher import GameServers

try:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack
except ImportError as err:  # pragma: no cover
    raise SystemExit(f"this example needs stable-baselines3: pip install './python[sb3]' ({err})")

TABLE_HEADER = (
    "| stage | runs | mean distance/run (m) | std (m) | mean speed (km/h) | hits/km | crashes | finished | exploration |\n"
    "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n"
)
SEGMENT_M = 5.0


def exploration(runs, stage_length_m: float) -> float:
    """Share of the stage's 5 m segments covered by the runs' [start, end] spans."""
    n = max(int(math.ceil(max(stage_length_m, 0.0) / SEGMENT_M)), 1)
    index = lambda s: min(int(math.floor(max(s, 0.0) / SEGMENT_M)), n - 1)
    driven = [False] * n
    for r in runs:
        a, b = r["start_m"], r["end_m"]
        if not (math.isfinite(a) and math.isfinite(b)):
            continue
        for i in range(index(min(a, b)), index(max(a, b)) + 1):
            driven[i] = True
    return sum(driven) / n


def figures(runs, stage_length_m: float) -> dict:
    count = len(runs)
    distances = [max(r["distance_m"], 0.0) for r in runs]
    mean = sum(distances) / count if count else 0.0
    std = math.sqrt(sum((d - mean) ** 2 for d in distances) / count) if count else 0.0
    frames = sum(r["frames"] for r in runs)
    speed = sum(r["avg_speed_kmh"] * r["frames"] for r in runs) / frames if frames else 0.0
    hits = sum(r["hits"] for r in runs)
    km = sum(distances) / 1000.0
    return {
        "runs": count, "total_km": km, "mean_distance_m": mean, "std_distance_m": std,
        "mean_speed_kmh": speed, "hits": hits, "hits_per_km": hits / km if km > 0 else None,
        "crashes": sum(1 for r in runs if r["crashed"]),
        "finished": sum(1 for r in runs if r["end_reason"] == "finished"),
        "exploration": exploration(runs, stage_length_m),
    }


def table_row(stage: str, f: dict, stage_length_m: float) -> str:
    hpk = "n/a" if f["hits_per_km"] is None else f"{f['hits_per_km']:.2f}"
    # A stage of no known length (a foreign game's) has no exploration.
    explored = f"{f['exploration'] * 100:.1f}%" if stage_length_m > 0 else "n/a"
    return (
        f"| {stage} | {f['runs']} | {f['mean_distance_m']:.1f} | {f['std_distance_m']:.1f} | "
        f"{f['mean_speed_kmh']:.1f} | {hpk} | {f['crashes']} | {f['finished']} | {explored} |\n"
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", type=Path, required=True, help="model.zip from train_ppo.py (its config.json beside it)")
    p.add_argument("--runs", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--respawn", choices=["start", "random-checkpoint"], default="random-checkpoint")
    p.add_argument("--max-steps", type=int, default=3000, help="game frames per run at most (0: the game's own limit)")
    p.add_argument("--stage", help="default: the stage it was trained on")
    p.add_argument("--greedy", action="store_true", help="the likeliest action instead of a sample")
    p.add_argument("--address", help="a game server to use instead of starting one")
    p.add_argument("--rally-bin")
    p.add_argument("--reward", help="also sum this reward per run (mnih, ours, ..., or game: the game's own) and print the mean return")
    p.add_argument("--out", type=Path, help="write runs.csv and summary.json here")
    args = p.parse_args()
    if args.runs < 1:
        raise SystemExit("--runs must be at least 1")

    config_path = args.model.with_name("config.json")
    config = json.loads(config_path.read_text()) if config_path.exists() else {}
    env_cfg = config.get("env", {})
    stage = args.stage or env_cfg.get("stage", "coast")
    image_size = env_cfg.get("image_size", 84)
    action_repeat = env_cfg.get("action_repeat", 4)
    frame_stack = config.get("frame_stack", 4)

    servers = None
    address = args.address
    if address is None:
        servers = GameServers(1, track=stage, rally_bin=args.rally_bin)
        address = servers.addresses[0]
    env = RallyEnv(address, stage=stage, image_size=image_size, action_repeat=action_repeat,
                   respawn=args.respawn, max_frames=args.max_steps, reward=args.reward or "ours")
    welcome = env.welcome
    venv = VecFrameStack(DummyVecEnv([lambda: env]), n_stack=frame_stack)
    model = PPO.load(args.model, device="cpu")
    print(
        f"evaluating {args.model} (PPO, action repeat {action_repeat}) on {welcome.stage} "
        f"({welcome.stage_length_m / 1000:.2f} km): {args.runs} runs, start {args.respawn}, "
        f"at most {args.max_steps or 'the game limit of'} frames, seed {args.seed}",
        flush=True,
    )
    # One game session seeded by --seed; the later runs are its next runs (rally eval's way).
    venv.seed(args.seed)
    obs = venv.reset()
    runs = []
    try:
        while len(runs) < args.runs:
            action, _ = model.predict(obs, deterministic=args.greedy)
            obs, _, dones, infos = venv.step(action)
            if dones[0]:
                run = dict(infos[0]["run"], run=len(runs))
                runs.append(run)
                print(f"run {run['run']}: {run['distance_m']:.1f} m, {run['avg_speed_kmh']:.1f} km/h, "
                      f"{run['hits']} hits, {run['end_reason']}", flush=True)
    finally:
        venv.close()
        if servers is not None:
            servers.close()
    f = figures(runs, welcome.stage_length_m)
    if args.reward:
        f["mean_return"] = sum(r["total_reward"] for r in runs) / len(runs)
    else:
        for r in runs:  # rally eval computes no reward by default: an empty column
            r["total_reward"] = None
    print(TABLE_HEADER + table_row(welcome.stage, f, welcome.stage_length_m), end="")
    if args.reward:
        print(f"mean return per run ({args.reward}): {f['mean_return']:.3f}")
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        columns = ["run", "start_m", "end_m", "distance_m", "frames", "time_s", "avg_speed_kmh",
                   "max_speed_kmh", "hits", "end_reason", "crashed", "end_x_m", "end_y_m", "total_reward"]
        with open(args.out / "runs.csv", "w", newline="") as out:
            writer = csv.DictWriter(out, fieldnames=columns, extrasaction="ignore")
            writer.writeheader()
            for run in runs:  # values to 2 decimals, as rally's runs.csv
                writer.writerow({k: round(v, 4 if k == "total_reward" else 2) if isinstance(v, float) else v
                                 for k, v in run.items()})
        summary = {"stage": welcome.stage, "model": str(args.model), "config": vars(args) | {"model": str(args.model), "out": str(args.out)}, "figures": f, "runs": runs}
        (args.out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
        print(f"wrote {args.out}/summary.json and {args.out}/runs.csv")


if __name__ == "__main__":
    main()
