#!/usr/bin/env python3
"""Markdown table from tools/peers.sh results (results.jsonl, agree.txt)."""
import json
import sys

rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
agree = {}
for line in open(sys.argv[2]):
    path, d = line.rsplit(None, 1)
    agree[path.rsplit("/", 1)[-1][:-4]] = float(d)

print("| mesh | vertices | libigl precompute / iteration | ours, 1 thread | ratio | ours, 2 threads | ratio "
      "| libigl E@10 | ours accelerated: iterations (time) to reach it | plain: time for 10 | peak RSS libigl / ours | max distance to libigl |")
print("|---|---|---|---|---|---|---|---|---|---|---|---|")
for r in rows:
    goal = r["igl_energy"]
    acc = r["acc_energies"]
    reached = next((k for k, e in enumerate(acc) if e <= goal), None)
    # time of the accelerated run up to that iteration: scale total by the fraction
    acc_time = r["acc_total"] * (reached / (len(acc) - 1)) if reached else float("nan")
    print(f"| {r['mesh']} | {r['vertices']:,} "
          f"| {r['igl_pre']:.3f} s / {r['igl_iter'] * 1e3:.1f} ms "
          f"| {r['t1_pre']:.3f} s / {r['t1_iter'] * 1e3:.1f} ms "
          f"| {r['t1_pre'] / r['igl_pre']:.2f} / {r['t1_iter'] / r['igl_iter']:.2f} "
          f"| {r['t2_pre']:.3f} s / {r['t2_iter'] * 1e3:.1f} ms "
          f"| {r['t2_pre'] / r['igl_pre']:.2f} / {r['t2_iter'] / r['igl_iter']:.2f} "
          f"| {goal:.5g} | {reached if reached is not None else '>10'} ({acc_time * 1e3:.0f} ms) "
          f"| {r['t1_total'] * 1e3:.0f} ms "
          f"| {r['igl_peak_kb'] / 1024:.0f} / {r['t1_peak_kb'] / 1024:.0f} MiB "
          f"| {agree.get(r['mesh'], float('nan')):.1e} |")
