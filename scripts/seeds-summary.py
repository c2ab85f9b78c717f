#!/usr/bin/env python3
"""The table of a multi-seed learning benchmark (scripts/bench-seeds.sh), from its run folders.

    scripts/seeds-summary.py MINUTES OUT_DIR RUN_FOLDER...

Each folder is named ...-<variant>-seed<N> and holds metrics.csv, runs.csv and the evaluations
eval/untrained and eval/final (scripts/bench-learning.sh). Per run and per variant (mean and
worst over its seeds): the final evaluation (distance per run, speed, hits per km, the ratio to
the untrained network's distance), the training rate, the collapse figures and the share of
the training runs of the last quarter that ended stuck. Writes OUT_DIR/summary.md and prints it.

The collapse figures: after the first quarter of MINUTES, the lowest rolling training distance
as a share of its best so far, over three windows: the learner's own (metrics.csv, the mean of
its last 50 runs, with the longest stretch below half) and the means of the last 100 and 200
finished runs (runs.csv, taken once a second as the learner takes its own). Issue 12's rule,
never below half, is judged on the 100-run window (the `collapse` column): the shortest window
whose own noise does not break it. A policy frozen at a run's late level breaks the rule on the
50-run window in up to 4 of 40 runs by chance alone, on 100 runs in none (lowest 0.57-0.61 at
worst; scripts/rule-noise.py, docs/log/2026-12-training.md "The rule's noise floor").
"""
import csv
import json
import re
import sys
from collections import defaultdict


def worst_share(rows, minutes):
    """After the first quarter of the budget: the min over rows of distance / best distance so
    far, and the longest stretch (s) the distance stayed below half the best, which tells a
    dip of a few seconds (the 50-run window spans only seconds once runs are short and many)
    from a collapse that lasts."""
    best, worst, longest, since = 0.0, None, 0.0, None
    for r in rows:
        if int(r["runs_total"]) == 0:
            continue
        t, d = float(r["uptime_s"]), float(r["mean_distance_m"])
        best = max(best, d)
        if t >= minutes * 60 / 4 and best > 0:
            worst = d / best if worst is None else min(worst, d / best)
            if d < best / 2:
                since = t if since is None else since
                longest = max(longest, t - since + 1)
            else:
                since = None
    return worst, (longest if worst is not None else None)


RULE_WINDOW = 100  # runs: the window issue 12's rule is judged on (see the module comment)
RULE_SHARE = 0.5  # the rule: never below this share of the best so far


def collapses(share):
    """Whether a run's lowest share on the rule's window breaks issue 12's rule."""
    return share is not None and share < RULE_SHARE


def worst_share_of_window(runs, minutes, window):
    """The collapse figure over the mean of the last `window` finished runs (runs.csv's rows, in
    the order they finished), taken once a second as the learner's status takes its own: after
    the first quarter, the lowest mean / best so far."""
    best, worst, total, second = 0.0, None, 0.0, None
    for i, r in enumerate(runs):
        total += float(r["distance_m"])
        if i >= window:
            total -= float(runs[i - window]["distance_m"])
        t = float(r["uptime_s"])
        if i + 1 < window or int(t) == second:
            continue
        second = int(t)
        mean = total / window
        best = max(best, mean)
        if t >= minutes * 60 / 4 and best > 0:
            worst = mean / best if worst is None else min(worst, mean / best)
    return worst


def stuck_share(runs, minutes):
    """Share of the training runs (runs.csv's rows) of the budget's last quarter that ended stuck."""
    late = [r for r in runs if float(r["uptime_s"]) >= minutes * 60 * 3 / 4]
    return sum(r["end_reason"] == "stuck" for r in late) / len(late) if late else None


def main():
    minutes, out, folders = float(sys.argv[1]), sys.argv[2], sys.argv[3:]
    by_variant = defaultdict(list)
    for folder in folders:
        variant, seed = re.search(r"-([^-]+)-seed(\d+)$", folder.rstrip("/")).groups()
        fig = lambda which: json.load(open(f"{folder}/eval/{which}/summary.json"))["figures"]
        u, f = fig("untrained"), fig("final")
        rows = list(csv.DictReader(open(f"{folder}/metrics.csv")))
        runs = list(csv.DictReader(open(f"{folder}/runs.csv")))
        share, below = worst_share(rows, minutes)
        half = rows[len(rows) // 2:]
        by_variant[variant].append(dict(
            seed=int(seed), distance=f["mean_distance_m"], speed=f["mean_speed_kmh"],
            hits=f["hits_per_km"] or 0.0,
            ratio=f["mean_distance_m"] / max(u["mean_distance_m"], 1e-9),
            steps=int(rows[-1]["env_steps"]),
            rate=sum(float(r["env_steps_per_s"]) for r in half) / max(len(half), 1),
            share=share, below=below,
            share100=worst_share_of_window(runs, minutes, RULE_WINDOW),
            share200=worst_share_of_window(runs, minutes, 200),
            stuck=stuck_share(runs, minutes)))

    opt = lambda x, fmt: "n/a" if x is None else format(x, fmt)
    verdict = lambda x: "n/a" if x is None else ("COLLAPSE" if collapses(x) else "no")
    lines = ["| variant | seed | final distance/run (m) | speed (km/h) | hits/km | x untrained | "
             "lowest/best after 1/4, 50 runs | longest below half (s) | "
             f"lowest/best, {RULE_WINDOW} runs | lowest/best, 200 runs | collapse | "
             "stuck, last 1/4 | env steps | env steps/s |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: | ---: | ---: |"]
    for v, rs in by_variant.items():
        for r in sorted(rs, key=lambda r: r["seed"]):
            lines.append(
                f"| {v} | {r['seed']} | {r['distance']:.1f} | {r['speed']:.1f} | {r['hits']:.2f} | "
                f"{r['ratio']:.2f} | {opt(r['share'], '.2f')} | {opt(r['below'], '.0f')} | "
                f"{opt(r['share100'], '.2f')} | {opt(r['share200'], '.2f')} | "
                f"{verdict(r['share100'])} | {opt(r['stuck'], '.0%')} | "
                f"{r['steps']} | {r['rate']:.0f} |")
    lines += ["", "| variant | seeds | distance/run: mean (worst) | x untrained: mean (worst) | "
              f"speed: mean (worst) | lowest/best, 50 runs: worst | lowest/best, {RULE_WINDOW} runs: worst | "
              "lowest/best, 200 runs: worst | seeds that collapse | env steps/s: mean |",
              "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for v, rs in by_variant.items():
        mean = lambda k: sum(r[k] for r in rs) / len(rs)
        worst = lambda k: min(r[k] for r in rs)
        lowest = lambda k: min((r[k] for r in rs if r[k] is not None), default=None)
        collapsed = sum(collapses(r["share100"]) for r in rs)
        lines.append(
            f"| {v} | {len(rs)} | {mean('distance'):.1f} ({worst('distance'):.1f}) | "
            f"{mean('ratio'):.2f} ({worst('ratio'):.2f}) | {mean('speed'):.1f} ({worst('speed'):.1f}) | "
            f"{opt(lowest('share'), '.2f')} | {opt(lowest('share100'), '.2f')} | "
            f"{opt(lowest('share200'), '.2f')} | {collapsed} of {len(rs)} | {mean('rate'):.0f} |")
    text = "\n".join(lines)
    open(f"{out}/summary.md", "w").write(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
