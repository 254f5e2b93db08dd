"""Are a realtime run's late messages bursts? (docs/delay-study.md, "Real delays")

    python docs/delay-study/bursts.py LOG.mcap [--seeds 10]

For the actuate and sense channels of a recorded run: a message of step k is *stale* if it
was not used at step k (delivered later, or never). Prints, for the run's own fates (exact)
and for fates drawn from the same per-link distributions (sampled, as `--latency-mode
sampled` draws them), the share of stale messages, the longest run of consecutive stale steps
on one link, and the share of steps at which at least half of the agents were stale at once.
"""

from __future__ import annotations

import argparse
import sys

from agent.latency import WORLD
from tools.log.reader import open_log
from world.fates import fates_from_log, sampled


def burst_stats(f, ids, steps, channel):
    links = [(a, WORLD) for a in ids] if channel == "actuate" else [(WORLD, a) for a in ids]
    stale = {link: [f.delivery(channel, *link, k, f.dt) != k for k in range(steps)]
             for link in links}
    share = sum(map(sum, stale.values())) / (len(links) * steps)
    longest = 0
    for s in stale.values():
        run = 0
        for x in s:
            run = run + 1 if x else 0
            longest = max(longest, run)
    together = sum(sum(stale[link][k] for link in links) * 2 >= len(links)
                   for k in range(steps)) / steps
    return share, longest, together


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("log")
    ap.add_argument("--seeds", type=int, default=10)
    a = ap.parse_args()
    log = open_log(a.log)
    sc = log.scenario
    exact = fates_from_log(log)
    print("| channel | fates | stale share | longest stale run on one link (steps) | "
          "steps with half the agents stale at once |")
    print("|---|---|---|---|---|")
    for ch in ("actuate", "sense"):
        s, lg, tg = burst_stats(exact, sc.ids, sc.steps, ch)
        print(f"| {ch} | real (exact) | {s:.3f} | {lg} | {tg:.4f} |")
        got = [burst_stats(sampled(exact, sc.ids, k), sc.ids, sc.steps, ch)
               for k in range(a.seeds)]
        print(f"| {ch} | sampled, {a.seeds} seeds | {min(g[0] for g in got):.3f}-"
              f"{max(g[0] for g in got):.3f} | {min(g[1] for g in got)}-"
              f"{max(g[1] for g in got)} | {min(g[2] for g in got):.4f}-"
              f"{max(g[2] for g in got):.4f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
