"""Numbers of docs/delay-study.md, read from the sweeps' results.csv (csv module only).

    .venv/bin/python docs/delay-study/analyze.py docs/delay-study/two-peer [...]

For each sweep directory given: per method, a table per delay value (seeds pooled) and the
thresholds the study quotes. d is the scenario's safety distance (0.5 m in both papers'
scenarios); "violated" means min_distance <= d in a run, as the sweep's collision column does.
"""

from __future__ import annotations

import csv
import json
import sys
from collections import defaultdict
from pathlib import Path

D_SAFE = 0.5
AUDIT = ("eps_below_theorem3", "eps_below_theorem2", "amax_during_rvf", "speed_above_M1bar",
         "latency", "assumption1", "assumption2", "assumption3")


def num(s: str) -> float | None:
    return None if s in ("", "None") else float(s)


def fmt(x: float | None, p: int = 3) -> str:
    return "-" if x is None else f"{x:.{p}f}"


def analyze(folder: Path) -> None:
    with open(folder / "results.csv", newline="") as f:
        reader = csv.DictReader(f)
        key = (reader.fieldnames or [""])[0]
        rows = list(reader)
    print(f"## {folder.name}: {len(rows)} runs, varied {key}\n")
    by: dict[str, dict[float, list[dict[str, str]]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        by[r["method"]][float(r[key])].append(r)
    for m in sorted(by):
        pts = by[m]
        print(f"### {m}\n")
        print(f"| {key} | runs | min d (min over seeds) | mean min d | seeds <= d | converged "
              "| mean conv. time [s] | max conv. time [s] | mean switches | mean jumps "
              "| mean u_total_variation | max speed [m/s] |")
        print("|" + "---|" * 12)
        first_viol = first_nonconv = first_noconv = None
        all_viol_from = None
        for x in sorted(pts):
            rs = pts[x]
            md = [float(r["min_distance"]) for r in rs]
            viol = sum(v <= D_SAFE for v in md)
            conv = [float(r["convergence_time"]) for r in rs if r["converged"] == "True"]
            sw = [int(r["rvf_switches"]) for r in rs]
            jp = [int(r["rvf_jumps"]) for r in rs]
            sp = [float(r["max_speed"]) for r in rs]
            tv = [float(r["u_total_variation"]) for r in rs]
            if viol and first_viol is None:
                first_viol = x
            if viol == len(rs):
                all_viol_from = x if all_viol_from is None else all_viol_from
            else:
                all_viol_from = None
            if len(conv) < len(rs) and first_nonconv is None:
                first_nonconv = x
            if not conv and first_noconv is None:
                first_noconv = x
            print(f"| {x:g} | {len(rs)} | {min(md):.3f} | {sum(md) / len(md):.3f} | {viol} "
                  f"| {len(conv)}/{len(rs)} | {fmt(sum(conv) / len(conv) if conv else None, 2)} "
                  f"| {fmt(max(conv) if conv else None, 2)} | {sum(sw) / len(sw):.1f} "
                  f"| {sum(jp) / len(jp):.1f} | {sum(tv) / len(tv):.1f} | {max(sp):.2f} |")
        print()
        print(f"- first {key} with min_distance <= {D_SAFE} in some seed: {first_viol}")
        print(f"- every seed violates d from this value on (to the end of the sweep): "
              f"{all_viol_from}")
        print(f"- first {key} where some seed does not converge: {first_nonconv}")
        print(f"- first {key} where no seed converges: {first_noconv}")
        verdicts: dict[str, int] = defaultdict(int)
        flags: dict[str, int] = defaultdict(int)
        for x in pts:
            for r in pts[x]:
                verdicts[r["audit_verdict"]] += 1
                for c in AUDIT:
                    if r[f"audit_{c}"] != "":
                        flags[c] += 1
        print(f"- audit verdicts: {dict(verdicts)}")
        print(f"- audit flags (runs flagged, of {sum(len(v) for v in pts.values())}): "
              f"{dict(flags)}")
        lost = defaultdict(int)
        for x in pts:
            for r in pts[x]:
                for ch, n in json.loads(r["messages_lost"] or "{}").items():
                    lost[ch] += n
        print(f"- messages lost (all runs): {dict(lost)}\n")


if __name__ == "__main__":
    for a in sys.argv[1:]:
        analyze(Path(a))
