#!/usr/bin/env python3
"""Trains Stable-Baselines3 PPO on a rally stage through rally_gym, with Atari-like settings:
8 envs, 84 x 84 RGB images, 4-frame stack (VecFrameStack), action repeat 4, CnnPolicy, the
hyperparameters of rl-baselines3-zoo's Atari PPO. Stops after --minutes of wall-clock time.

    pip install "./python[sb3]"        # stable-baselines3 (and torch)
    python python/examples/train_ppo.py --minutes 30 --seed 0 --out runs/ppo-coast

Starts its own `rally game` servers (the rally binary: $RALLY_BIN, `rally` on PATH, or the
repository's target/{release,debug}/rally) unless given --address. Writes to --out:
model.zip (the policy), config.json (what eval_ppo.py needs to rebuild the envs) and
episodes.csv (one row per finished run: distance, speed, hits, end reason, return).
Evaluate with python/examples/eval_ppo.py --model OUT/model.zip.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from collections import deque
from pathlib import Path

from rally_gym import RallyEnv
from rally_gym.launcher import GameServers

try:
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecFrameStack
except ImportError as err:  # pragma: no cover - a message for people
    raise SystemExit(f"this example needs stable-baselines3: pip install './python[sb3]' ({err})")

EPISODE_COLUMNS = [
    "timesteps", "wall_s", "env", "start_m", "distance_m", "frames", "avg_speed_kmh",
    "max_speed_kmh", "hits", "end_reason", "crashed", "return",
]


def linear(start: float):
    """SB3 schedule: from `start` down to 0 over the run (progress_remaining goes 1 -> 0)."""
    return lambda progress_remaining: start * progress_remaining


class Budget(BaseCallback):
    """Stops learning after `seconds` of wall-clock time; logs each finished run to a CSV."""

    def __init__(self, seconds: float, csv_path: Path, every_s: float = 30.0):
        super().__init__()
        self.seconds = seconds
        self.every_s = every_s
        self.file = open(csv_path, "w", newline="")
        self.writer = csv.DictWriter(self.file, fieldnames=EPISODE_COLUMNS)
        self.writer.writeheader()
        self.recent = deque(maxlen=50)
        self.runs = 0

    def _on_training_start(self) -> None:
        self.start = time.monotonic()
        self.last_print = self.start

    def _on_step(self) -> bool:
        now = time.monotonic()
        for i, info in enumerate(self.locals["infos"]):
            run = info.get("run")
            if run is None:
                continue
            self.runs += 1
            self.recent.append(run["distance_m"])
            self.writer.writerow({
                "timesteps": self.num_timesteps, "wall_s": round(now - self.start, 1), "env": i,
                "start_m": round(run["start_m"], 2), "distance_m": round(run["distance_m"], 2),
                "frames": run["frames"], "avg_speed_kmh": round(run["avg_speed_kmh"], 2),
                "max_speed_kmh": round(run["max_speed_kmh"], 2), "hits": run["hits"],
                "end_reason": run["end_reason"], "crashed": run["crashed"],
                "return": round(run["total_reward"], 3),
            })
        if now - self.last_print >= self.every_s:
            self.last_print = now
            self.file.flush()
            mean = sum(self.recent) / len(self.recent) if self.recent else 0.0
            print(
                f"{now - self.start:7.0f} s  {self.num_timesteps:9d} steps  {self.runs:6d} runs  "
                f"mean distance of the last {len(self.recent)}: {mean:7.1f} m",
                flush=True,
            )
        return now - self.start < self.seconds

    def _on_training_end(self) -> None:
        self.file.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=30.0, help="wall-clock training budget")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("runs/ppo-coast"))
    p.add_argument("--stage", default="coast")
    p.add_argument("--envs", type=int, default=8)
    p.add_argument("--servers", type=int, default=2, help="rally game servers to start (envs share them)")
    p.add_argument("--address", action="append", help="use this game server (repeatable) instead of starting some")
    p.add_argument("--image-size", type=int, default=84)
    p.add_argument("--action-repeat", type=int, default=4)
    p.add_argument("--frame-stack", type=int, default=4)
    p.add_argument("--reward", default="ours", help="mnih, ours, ours-margin, ours-sigmoid")
    p.add_argument("--crash-penalty", type=float, default=0.0)
    p.add_argument("--vec", choices=["subproc", "dummy"], default="subproc", help="SB3 vector env: a process per env, or all in this one")
    p.add_argument("--device", default="auto")
    p.add_argument("--rally-bin", help="the rally binary (default: $RALLY_BIN, PATH, the repository's target/)")
    args = p.parse_args()

    args.out.mkdir(parents=True, exist_ok=True)
    servers = None
    if args.address:
        addresses = args.address
    else:
        servers = GameServers(args.servers, track=args.stage, rally_bin=args.rally_bin,
                              extra_args=["--max-connections", str(args.envs + 4)])
        addresses = servers.addresses
    env_kwargs = dict(
        stage=args.stage, image_size=args.image_size, action_repeat=args.action_repeat,
        reward=args.reward, crash_penalty=args.crash_penalty, respawn="start",
    )

    def make(i: int):
        address = addresses[i % len(addresses)]
        return lambda: Monitor(RallyEnv(address, **env_kwargs))

    vec_cls = SubprocVecEnv if args.vec == "subproc" else DummyVecEnv
    venv = VecFrameStack(vec_cls([make(i) for i in range(args.envs)]), n_stack=args.frame_stack)
    model = PPO(
        "CnnPolicy", venv, seed=args.seed, device=args.device, verbose=0,
        n_steps=128, n_epochs=4, batch_size=256, learning_rate=linear(2.5e-4),
        clip_range=linear(0.1), ent_coef=0.01, vf_coef=0.5, gamma=0.99, gae_lambda=0.95,
    )
    config = {**vars(args), "out": str(args.out), "env": env_kwargs, "algorithm": "PPO", "policy": "CnnPolicy"}
    (args.out / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    print(f"training PPO on {args.stage} for {args.minutes} min: {args.envs} envs on {', '.join(addresses)}; writing {args.out}", flush=True)
    budget = Budget(args.minutes * 60.0, args.out / "episodes.csv")
    started = time.monotonic()
    try:
        model.learn(total_timesteps=10**12, callback=budget)
    finally:
        model.save(args.out / "model.zip")
        venv.close()
        if servers is not None:
            servers.close()
    wall = time.monotonic() - started
    print(f"done: {model.num_timesteps} env steps ({model.num_timesteps * args.action_repeat} game frames) "
          f"in {wall:.0f} s, {budget.runs} runs; saved {args.out / 'model.zip'}")


if __name__ == "__main__":
    main()
