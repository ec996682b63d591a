#!/usr/bin/env bash
# What each slow frame of the plugin bench's case 2 (a handle added to a 50k-vertex mesh and
# taken away, eight times) waited for, from the kernel's scheduler trace. Usage:
#
#   tools/frame-causes.sh [RUNS]
#
# Linux, as root (the trace is the kernel's tracefs, mounted here if it is not). Builds the
# bench, runs its case 2 RUNS times (default 3) with the scheduler's switch and wakeup events
# traced and each frame's start and end marked (DEFORM_BENCH_TRACE_MARKER), and prints for each
# run the frames over 1.25x the median steady frame with what took the cores' time during them
# (tools/frame_causes.py). Tracing makes each switch a little dearer, so a traced run has
# somewhat more slow frames than a plain one. Keeps the traces in $BENCH_OUT
# (default /tmp/deform-bench).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
runs="${1:-3}"
W="${BENCH_OUT:-/tmp/deform-bench}"
T=/sys/kernel/tracing
mkdir -p "$W"
[ -e "$T/trace_marker" ] || mount -t tracefs nodev "$T"

export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/bevy_deform/target}"
bench=$(cargo bench --manifest-path "$root/Cargo.toml" -p bevy_deform --bench plugin --no-run 2>&1 |
  sed -n 's/.*Executable .*(\(.*\))$/\1/p' | tail -1)
[ -x "$bench" ] || { echo "could not build the plugin bench" >&2; exit 1; }

# a buffer not yet expanded reads "7 (expanded: 1408)": the size to restore is the expanded one
buffer_kb=$(sed -n 's/.*expanded: \([0-9]*\).*/\1/p; t; s/^\([0-9]*\).*/\1/p' "$T/buffer_size_kb")
restore() {
  echo 0 > "$T/tracing_on"
  echo 0 > "$T/events/sched/sched_switch/enable"
  echo 0 > "$T/events/sched/sched_wakeup/enable"
  echo 0 > "$T/options/record-tgid"
  echo "$buffer_kb" > "$T/buffer_size_kb"
}
trap restore EXIT
echo 1 > "$T/options/record-tgid"
echo 1 > "$T/events/sched/sched_switch/enable"
echo 1 > "$T/events/sched/sched_wakeup/enable"
echo 65536 > "$T/buffer_size_kb"
for r in $(seq 1 "$runs"); do
  echo 0 > "$T/tracing_on"
  echo > "$T/trace"
  echo 1 > "$T/tracing_on"
  DEFORM_BENCH_TRACE_MARKER="$T/trace_marker" "$bench" 2 > "$W/frames-$r.txt"
  echo 0 > "$T/tracing_on"
  cp "$T/trace" "$W/trace-$r.txt"
  cp "$T/saved_tgids" "$W/tgids-$r.txt"
  echo "run $r: $(grep '^50k' "$W/frames-$r.txt")"
  python3 "$root/tools/frame_causes.py" "$W/trace-$r.txt" "$W/tgids-$r.txt"
done
