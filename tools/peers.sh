#!/usr/bin/env bash
# Side-by-side ARAP benchmark: libigl (pip `libigl`) and `deform arap` on the same meshes and
# constraints, in one run, with ratios. Usage:
#
#   tools/peers.sh                 # generated bars of 20k and 80k vertices + the armadillo
#   tools/peers.sh bar5000 bar20000 armadillo
#
# Needs python3 with libigl and numpy (`pip install libigl`), the peers harness (the scripts that
# run libigl, Open3D and CGAL on one problem) in $PEERS, the research meshes in
# $DEFORM_RESEARCH_DATA (for the armadillo) and /usr/bin/time. Writes the table to stdout and keeps its
# work files in $BENCH_OUT (default /tmp/deform-bench). $REPEAT (default 3) runs of each, libigl's and
# ours in turns; the table keeps each one's fastest.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
PEERS="${PEERS:?set PEERS to the peers harness folder}"
DATA="${DEFORM_RESEARCH_DATA:-}"
W="${BENCH_OUT:-/tmp/deform-bench}"
REPEAT="${REPEAT:-3}"
mkdir -p "$W"
meshes=("$@")
[ ${#meshes[@]} -eq 0 ] && meshes=(bar20000 bar80000 armadillo)

export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/bevy_deform/target}"
cargo build --quiet --release -p deform_cli --manifest-path "$root/Cargo.toml"
DEFORM="$CARGO_TARGET_DIR/release/deform"

peak_kb() { grep "Maximum resident set size" "$1" | awk '{print $NF}'; }

: > "$W/results.jsonl"
for m in "${meshes[@]}"; do
  case "$m" in
    bar*) [ -f "$W/$m.obj" ] || python3 "$PEERS/make_bar.py" "${m#bar}" "$W/$m.obj" >/dev/null ;;
    armadillo) cp "$DATA/meshes/armadillo_remeshed.obj" "$W/$m.obj" ;;
    *) echo "unknown mesh $m" >&2; exit 2 ;;
  esac
  python3 "$PEERS/make_constraints.py" "$W/$m.obj" "$W/$m.txt" >/dev/null
  # libigl on one thread, then ours (one thread, both cores, accelerated on one thread), taken
  # in turns, repeat after repeat, so that a noisy stretch of a shared machine falls on both
  for r in $(seq "$REPEAT"); do
    OMP_NUM_THREADS=1 taskset -c 0 /usr/bin/time -v -o "$W/$m.igl.time.$r" \
      python3 "$PEERS/run_igl.py" "$W/$m.obj" "$W/$m.txt" 10 "$W/$m.igl.obj" > "$W/$m.igl.json.$r"
    for variant in t1 t2 acc; do
      case $variant in
        t1) args=(--threads 1); pin=(taskset -c 0) ;;
        t2) args=(--threads 2); pin=() ;;
        acc) args=(--threads 1 --accelerate); pin=(taskset -c 0) ;;
      esac
      "${pin[@]}" /usr/bin/time -v -o "$W/$m.$variant.time.$r" "$DEFORM" arap --mesh "$W/$m.obj" --constraints "$W/$m.txt" \
        --iterations 10 --weights cotangent "${args[@]}" -o "$W/$m.$variant.obj" --report "$W/$m.$variant.json.$r"
    done
  done
  python3 - "$m" "$W" "$REPEAT" >> "$W/results.jsonl" <<'PY'
import json, sys, statistics
m, w, repeat = sys.argv[1], sys.argv[2], int(sys.argv[3])
def peak(path):
    for line in open(path):
        if "Maximum resident set size" in line:
            return int(line.split()[-1])
igls = [json.loads(open(f"{w}/{m}.igl.json.{r}").read().strip().splitlines()[-1]) for r in range(1, repeat + 1)]
out = {"mesh": m, "vertices": igls[0]["n_vertices"], "igl_pre": min(r["precompute_s"] for r in igls),
       "igl_iter": min(r["per_iteration_s"] for r in igls), "igl_energy": igls[0]["energy"],
       "igl_peak_kb": max(peak(f"{w}/{m}.igl.time.{r}") for r in range(1, repeat + 1))}
for v in ("t1", "t2", "acc"):
    runs = [json.load(open(f"{w}/{m}.{v}.json.{r}")) for r in range(1, repeat + 1)]
    out[f"{v}_pre"] = min(r["precompute_seconds"] for r in runs)
    out[f"{v}_iter"] = min(statistics.median(r["per_iteration_seconds"]) for r in runs)
    out[f"{v}_total"] = min(sum(r["per_iteration_seconds"]) for r in runs)
    out[f"{v}_energies"] = runs[0]["energies"]
    out[f"{v}_peak_kb"] = max(peak(f"{w}/{m}.{v}.time.{r}") for r in range(1, repeat + 1))
print(json.dumps(out))
PY
  # agreement with libigl (one thread, same iterations)
  python3 - "$PEERS" "$W/$m.igl.obj" "$W/$m.t1.obj" "$W/$m.obj" >> "$W/agree.txt" <<'PY'
import sys
sys.path.insert(0, sys.argv[1])
import numpy as np
from arapio import read_obj
a, _ = read_obj(sys.argv[2]); b, _ = read_obj(sys.argv[3]); v, _ = read_obj(sys.argv[4])
print(sys.argv[4], np.linalg.norm(a - b, axis=1).max() / np.linalg.norm(v.max(0) - v.min(0)))
PY
done
python3 "$root/tools/peers_report.py" "$W/results.jsonl" "$W/agree.txt"
