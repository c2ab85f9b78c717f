#!/usr/bin/env python3
"""The dips of a training run (issue 12): every stretch after the first quarter of the run in
which the training distance (the mean of the learner's last 50 runs, metrics.csv) fell below
half of its best so far, with what the learning diagnostics did around it.

    scripts/dips.py [--from SECONDS] RUN_FOLDER [RUN_FOLDER...]

`--from` counts dips from that uptime instead of from a quarter of the run's (for a run stopped
before its budget: a quarter of the budget).

For each dip: when it began (uptime, env steps), how long it stayed below half, its depth
(lowest distance / best so far), and, 3 s before it began and at its lowest, the critic's mean
value, the entropy relative to ln 32, the mean and max gradient norm before clipping and the
mean staleness. A dip whose value and entropy move before the distance does is the critic and
the policy failing together (docs/log/2026-12-training.md, "Learning, diagnosed"); the probe's figures
(where the run has them) say whether the network changed on states that did not.
"""
import csv
import sys


def dips(rows, start=None):
    """Stretches below half of the best so far, from uptime `start` (default: a quarter of the
    run's uptime)."""
    rows = [r for r in rows if int(r["runs_total"]) > 0]
    if not rows:
        return []
    quarter = float(rows[-1]["uptime_s"]) / 4 if start is None else start
    best, out, current = 0.0, [], None
    for i, r in enumerate(rows):
        t, d = float(r["uptime_s"]), float(r["mean_distance_m"])
        if current is None:
            best = max(best, d)
        if t >= quarter and d < best / 2:
            if current is None:
                current = {"start": i, "lowest": i, "best": best}
            elif d < float(rows[current["lowest"]]["mean_distance_m"]):
                current["lowest"] = i
            current["end"] = i
        elif current is not None:
            out.append(current)
            current = None
            best = max(best, d)
    if current is not None:
        out.append(current)
    return [(rows, dip) for dip in out]


def before(rows, index, seconds):
    """The row about `seconds` before row `index`."""
    t = float(rows[index]["uptime_s"]) - seconds
    while index > 0 and float(rows[index]["uptime_s"]) > t:
        index -= 1
    return rows[index]


def figures(r):
    line = (
        f"value {float(r['value_mean']):7.1f}, entropy {float(r['entropy_rel']):.2f}, "
        f"|g| {float(r['grad_norm_mean']) / 1e3:6.1f} k (max {float(r['grad_norm_max']) / 1e3:6.1f} k), "
        f"staleness {float(r['mean_staleness']):.1f}"
    )
    # The shared features' health, in runs recorded since 21 December 2026.
    if r.get("features_zero_share") and r.get("lstm_saturated_share"):
        line += (
            f", encoder at 0 {float(r['features_zero_share']):.2f}, "
            f"LSTM saturated {float(r['lstm_saturated_share']):.2f}"
        )
    if r.get("features_abs_mean") and r.get("hidden_abs_mean"):
        line += (
            f", mean |encoder| {float(r['features_abs_mean']):.3g}, "
            f"mean |h| {float(r['hidden_abs_mean']):.3f}"
        )
    # The learner's step per update, in runs recorded since 22 December 2026.
    if r.get("update_norm_mean"):
        line += (
            f", step {float(r['update_norm_mean']):.3f} "
            f"(max {float(r['update_norm_max']):.3f}, {float(r['update_capped_share']):.0%} capped)"
        )
    # The workers' fixed probes (since 22 December 2026; empty in an interval without one):
    # the same network on the same states, so a change here is the network's own.
    if r.get("probe_value_mean"):
        line += (
            f"; probe: entropy {float(r['probe_entropy_rel'] or 'nan'):.2f}, "
            f"value {float(r['probe_value_mean']):.1f}, "
            f"mean |h| {float(r['probe_hidden_abs_mean']):.3f}, "
            f"KL {float(r['probe_kl_mean'] or 'nan'):.2g}"
        )
    return line


def main():
    args = sys.argv[1:]
    start = None
    if args[:1] == ["--from"] and len(args) > 1:
        start, args = float(args[1]), args[2:]
    if not args:
        sys.exit(__doc__)
    for folder in args:
        with open(f"{folder}/metrics.csv") as f:
            rows = list(csv.DictReader(f))
        found = dips(rows, start)
        since = "the first quarter" if start is None else f"{start:.0f} s"
        print(f"{folder}: {len(found)} dips below half of the best after {since}")
        for rows_, dip in found:
            # (not `start`: that is --from, for the next folders too)
            first, low, end = rows_[dip["start"]], rows_[dip["lowest"]], rows_[dip["end"]]
            lasted = float(end["uptime_s"]) - float(first["uptime_s"]) + 1
            depth = float(low["mean_distance_m"]) / dip["best"]
            print(
                f"  at {float(first['uptime_s']):7.1f} s ({int(first['env_steps']):,} env steps): "
                f"{lasted:.0f} s below half, lowest {float(low['mean_distance_m']):.0f} m = "
                f"{depth:.2f} of the best {dip['best']:.0f} m"
            )
            print(f"    3 s before: {figures(before(rows_, dip['start'], 3))}")
            print(f"    lowest:     {figures(low)}")


if __name__ == "__main__":
    main()
