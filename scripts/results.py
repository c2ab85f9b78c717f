#!/usr/bin/env python3
"""The tables of docs/results.md, from run folders, each row with the command that reproduces it.

    scripts/results.py [--minutes 30] RUN_FOLDER...   > table.md

Each folder is a run of scripts/bench-learning.sh or scripts/bench-seeds.sh (metrics.csv,
runs.csv, config.toml, eval/untrained and eval/final). The runs are grouped by the shipped
config they were trained with, found from their config.toml: configs/defaults.toml (rally
train's defaults for every key a shipped config changes) laid under each file of configs/ in
turn, the one whose every key the run's config.toml has (extra differing keys become flags,
e.g. `--envs-per-worker=12`). Per group, one row: the seeds, the final evaluation's distance per
run (mean and worst over the seeds), speed, hits per km, the ratio to the untrained network,
the seeds that break issue 12's rule (after the first quarter, the 100-run training distance
below half of its best: scripts/seeds-summary.py), the env steps, and the command:

    SEEDS="0 1" VARIANTS="NAME:--config=configs/experiments/NAME.toml" scripts/bench-seeds.sh 30

A run folder that matches no shipped config is listed as such, with the keys that differ from
the defaults, so that the config can be added to configs/experiments/ first.
"""
import argparse
import csv
import importlib.util
import json
import re
import sys
import tomllib
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"

# Keys that are flags of rally train, for a run that differs from its config only there.
FLAGS = {
    "actor.stage": "--track",
    "actor.envs_per_worker": "--envs-per-worker",
    "actor.action_repeat": "--action-repeat",
    "actor.reward": "--reward",
    "actor.respawn": "--respawn",
    "actor.crash_penalty": "--crash-penalty",
    "actor.augment": "--augment",
    "model.encoder": "--encoder",
    "model.head": "--head",
}


def summary_module():
    spec = importlib.util.spec_from_file_location("seeds_summary", ROOT / "scripts/seeds-summary.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def flat(table, prefix=""):
    """{"a3c.t_max": 20, ...} from a TOML table."""
    out = {}
    for key, value in table.items():
        if isinstance(value, dict):
            out.update(flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def load(path):
    with open(path, "rb") as f:
        return flat(tomllib.load(f))


def same(a, b):
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return abs(a - b) <= 1e-9 * max(1.0, abs(a), abs(b))
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    return a == b


def shipped():
    """(path relative to the repository, expected values) for each shipped config, the
    defaults first."""
    defaults = load(CONFIGS / "defaults.toml")
    files = [CONFIGS / "defaults.toml"] + sorted(
        p for p in CONFIGS.rglob("*.toml") if p.name != "defaults.toml")
    return defaults, [(p.relative_to(ROOT), {**defaults, **load(p)}) for p in files]


def match(run, defaults, configs):
    """The shipped config a run's values fit, with the flags for the keys that differ from it
    and have one; (None, differing keys) when none fits."""
    best = None
    for path, expected in configs:
        differ = [k for k, v in expected.items() if k in run and not same(run[k], v)]
        if all(k in FLAGS for k in differ) and (best is None or len(differ) < len(best[1])):
            best = (path, differ)
    if best is None:
        return None, [f"{k}={run[k]!r}" for k, v in defaults.items() if k in run and not same(run[k], v)]
    path, differ = best
    return path, [f"{FLAGS[k]}={run[k]}" for k in differ]


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=30.0, help="the runs' budget (default 30)")
    parser.add_argument("folders", nargs="+")
    args = parser.parse_args()
    ss = summary_module()
    defaults, configs = shipped()
    groups = defaultdict(list)
    unmatched = []
    for folder in args.folders:
        folder = Path(folder)
        run_config = load(folder / "config.toml")
        path, flags = match(run_config, defaults, configs)
        if path is None:
            unmatched.append((folder, flags))
            continue
        fig = lambda which: json.load(open(folder / "eval" / which / "summary.json"))["figures"]
        untrained, final = fig("untrained"), fig("final")
        metrics = list(csv.DictReader(open(folder / "metrics.csv")))
        runs = list(csv.DictReader(open(folder / "runs.csv")))
        groups[(str(path), tuple(flags))].append(dict(
            seed=int(run_config.get("actor.seed", 0)),
            distance=final["mean_distance_m"], speed=final["mean_speed_kmh"],
            hits=final["hits_per_km"] or 0.0,
            ratio=final["mean_distance_m"] / max(untrained["mean_distance_m"], 1e-9),
            steps=int(metrics[-1]["env_steps"]) if metrics else 0,
            share100=ss.worst_share_of_window(runs, args.minutes, ss.RULE_WINDOW)))

    minutes = f"{args.minutes:g}"
    lines = ["| config | seeds | distance/run: mean (worst) | speed | hits/km | x untrained: mean (worst) "
             "| seeds that collapse (100 runs) | env steps | command |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
    for (path, flags), rs in groups.items():
        rs.sort(key=lambda r: r["seed"])
        mean = lambda k: sum(r[k] for r in rs) / len(rs)
        seeds = " ".join(str(r["seed"]) for r in rs)
        name = Path(path).stem
        variant = name if path == "configs/defaults.toml" and not flags else \
            f"{name}:" + ",".join(([] if path == "configs/defaults.toml" else [f"--config={path}"]) + list(flags))
        command = f'SEEDS="{seeds}" VARIANTS="{variant}" scripts/bench-seeds.sh {minutes}'
        collapsed = sum(ss.collapses(r["share100"]) for r in rs)
        judged = sum(r["share100"] is not None for r in rs)
        steps = f"{min(r['steps'] for r in rs) / 1e6:.1f}-{max(r['steps'] for r in rs) / 1e6:.1f} M"
        label = path + (" " + " ".join(flags) if flags else "")
        lines.append(
            f"| `{label}` | {seeds} | {mean('distance'):.1f} m ({min(r['distance'] for r in rs):.1f}) "
            f"| {mean('speed'):.1f} km/h | {mean('hits'):.2f} | {mean('ratio'):.2f} ({min(r['ratio'] for r in rs):.2f}) "
            f"| {collapsed} of {judged} | {steps} | `{command}` |")
    print("\n".join(lines))
    for folder, keys in unmatched:
        print(f"\n{folder}: no shipped config fits (differs from configs/defaults.toml in "
              f"{', '.join(keys) or 'nothing'}); add one to configs/experiments/", file=sys.stderr)
    return 1 if unmatched else 0


if __name__ == "__main__":
    sys.exit(main())
