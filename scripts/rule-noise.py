#!/usr/bin/env python3
"""The noise floor of issue 12's collapse rule (docs/log/2026-12-training.md, "The rule's noise floor").

    scripts/rule-noise.py RUN_FOLDER [FROM_S TO_S] [--windows 50,100,200] [--trials 40]

The rule: after the first quarter of a 30-minute run, the rolling training distance (the mean
of the last W runs) never below half of its best so far. A policy that does not change still
has runs of very different lengths (a crash early, a long clean stretch), so the W-run mean
wanders. This draws runs at random, with replacement, from the run folder's own finished runs
between FROM_S and TO_S of uptime (default: its last quarter): a policy frozen at that level.
It orders them as the learner sees them, at the run's own rate, takes the W-run mean once per
second (as the learner's status does) and reports, over TRIALS such 30-minute runs, the lowest
mean / best so far after the first quarter. Dips well below this floor are the policy failing;
dips at it are the window's noise.
"""
import csv
import random
import statistics
import sys


def lowest_share(distances, runs_per_s, window, minutes, rng):
    n = int(runs_per_s * minutes * 60)
    xs = [rng.choice(distances) for _ in range(n)]
    step = max(1, round(runs_per_s))  # one status a second
    best, low, total = 0.0, 1.0, sum(xs[:window])
    for i in range(window, n):
        if i % step == 0:
            mean = total / window
            best = max(best, mean)
            if i >= n // 4:
                low = min(low, mean / best)
        total += xs[i] - xs[i - window]
    return low


def main():
    args = sys.argv[1:]
    windows, trials = [50, 100, 200], 40
    if "--windows" in args:
        i = args.index("--windows")
        windows = [int(w) for w in args[i + 1].split(",")]
        del args[i:i + 2]
    if "--trials" in args:
        i = args.index("--trials")
        trials = int(args[i + 1])
        del args[i:i + 2]
    if not args:
        sys.exit(__doc__)
    rows = list(csv.DictReader(open(f"{args[0]}/runs.csv")))
    end = max(float(r["uptime_s"]) for r in rows)
    t0, t1 = (float(args[1]), float(args[2])) if len(args) >= 3 else (end * 3 / 4, end)
    distances = [float(r["distance_m"]) for r in rows if t0 <= float(r["uptime_s"]) < t1]
    if len(distances) < 2 * max(windows):
        sys.exit(f"{len(distances)} runs between {t0:.0f} and {t1:.0f} s: too few")
    rate = len(distances) / (t1 - t0)
    mean, std = statistics.mean(distances), statistics.pstdev(distances)
    print(f"{args[0]}: {len(distances)} runs in {t0:.0f}-{t1:.0f} s, {rate:.1f} runs/s, "
          f"distance {mean:.1f} m (std {std:.1f}, {std / mean:.2f} of the mean)")
    rng = random.Random(1)
    for w in windows:
        lows = sorted(lowest_share(distances, rate, w, 30, rng) for _ in range(trials))
        failed = sum(low < 0.5 for low in lows)
        print(f"  window {w:4d} runs (~{w / rate:.0f} s): lowest/best after 1/4 median "
              f"{statistics.median(lows):.2f}, worst {lows[0]:.2f}; {failed}/{trials} frozen "
              f"runs break the rule")


if __name__ == "__main__":
    main()
