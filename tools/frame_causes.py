#!/usr/bin/env python3
"""What each slow frame of the plugin bench's case 2 waited for, from a scheduler trace.

Usage: frame_causes.py TRACE SAVED_TGIDS

TRACE is the kernel's tracefs `trace` file of a run with the `sched_switch` and `sched_wakeup`
events and the `record-tgid` option on, and the bench's frame markers
(`DEFORM_BENCH_TRACE_MARKER`); SAVED_TGIDS is tracefs' `saved_tgids` from the same run
(`tools/frame-causes.sh` makes both). Each frame over 1.25x the median of the steady frames is
put down to what the two kinds of lost core time during it were:

- "other processes": tasks outside the bench ran on the cores (their names and milliseconds);
- "a core idle while a bench thread waited": a core had nothing to run while one of the threads
  the frame waits for (the bench's, but for the async compute pool's, where the factorization
  runs) was ready to run and waiting behind another on the other core (the kernel placed two on
  one core and did not move one over);
- "slower work": neither covers half of the time the frame ran over, so the bench's own threads
  ran longer (memory shared with the work on the other core, say); the time a core idled with
  none of the bench's threads ready is given with it (one core's share of a two-thread solve
  finishing after the other's).
"""
import re
import statistics
import sys
from collections import defaultdict

LINE = re.compile(
    r"^\s*(?P<comm>.+?)-(?P<pid>\d+)\s+\(\s*(?P<tgid>[\d-]+)\)\s+\[(?P<cpu>\d+)\]\s+\S+\s+"
    r"(?P<time>[\d.]+): (?P<event>\w+): (?P<rest>.*)$"
)
SWITCH = re.compile(
    r"prev_comm=(?P<pcomm>.*) prev_pid=(?P<ppid>\d+) prev_prio=\d+ prev_state=(?P<state>\S+) ==> "
    r"next_comm=(?P<ncomm>.*) next_pid=(?P<npid>\d+) next_prio=\d+"
)
WAKEUP = re.compile(r"comm=(?P<comm>.*) pid=(?P<pid>\d+) prio=\d+ target_cpu=(?P<cpu>\d+)")
START = re.compile(r"deform-bench frame (\d+) start")
END = re.compile(r"deform-bench frame (\d+) end ([\d.]+) (\S+) iterations (\d+) solve ([\d.]+)")


def main(trace_path, tgids_path):
    tgid_of = {}
    for line in open(tgids_path):
        pid, tgid = line.split()
        tgid_of[int(pid)] = int(tgid)
    events, starts, frames, bench = [], {}, [], None
    for line in open(trace_path):
        m = LINE.match(line)
        if not m:
            continue
        t, cpu, event, rest = float(m["time"]), int(m["cpu"]), m["event"], m["rest"]
        if event == "tracing_mark_write":
            bench = int(m["tgid"])
            if s := START.search(rest):
                starts[int(s[1])] = t
            elif e := END.search(rest):
                n = int(e[1])
                if n in starts:
                    solve = f"{e[4]} iterations, solve {float(e[5]):.1f} ms"
                    frames.append((n, starts[n], t, float(e[2]), e[3], solve))
        elif event == "sched_switch" and (s := SWITCH.search(rest)):
            events.append((t, cpu, "switch", int(s["ppid"]), s["state"], int(s["npid"]), s["ncomm"]))
        elif event == "sched_wakeup" and (w := WAKEUP.search(rest)):
            events.append((t, cpu, "wakeup", int(w["pid"]), None, None, w["comm"]))
    if bench is None or not frames:
        sys.exit("no frame markers in the trace: was DEFORM_BENCH_TRACE_MARKER set?")
    ours = lambda pid: pid != 0 and tgid_of.get(pid) == bench
    base = statistics.median(f[3] for f in frames if f[4] == "steady")
    slow = [f for f in frames if f[3] > 1.25 * base]

    # replay the scheduler: what runs on each core, which threads wait ready to run
    running, ready, names = {}, set(), {}
    # the threads a frame waits for: the bench's, but for the async compute pool's (where the
    # factorization runs, beside the frames)
    frame_thread = lambda pid: ours(pid) and not names.get(pid, "").startswith("Async Compute")
    # frame -> (other processes' time by name, [a core idle while one of ours waited, a core idle
    # with nothing of ours ready])
    lost = {}
    k = 0
    windows = sorted((start, end, n) for n, start, end, *_ in slow)
    last_t = events[0][0] if events else 0.0
    for t, cpu, kind, pid, state, npid, comm in events:
        # account the interval [last_t, t) to the frames it overlaps
        while k < len(windows) and windows[k][1] <= last_t:
            k += 1
        j = k
        while j < len(windows) and windows[j][0] < t:
            start, end, n = windows[j]
            j += 1
            lo, hi = max(last_t, start), min(t, end)
            if hi <= lo:
                continue
            others, idle = lost.setdefault(n, (defaultdict(float), [0.0, 0.0]))
            waiting = any(frame_thread(p) for p in ready)
            for c, p in running.items():
                if p == 0:
                    idle[0 if waiting else 1] += hi - lo
                elif p != 0 and not ours(p):
                    others[names.get(p, str(p))] += hi - lo
        last_t = t
        if kind == "wakeup":
            if pid not in running.values():
                ready.add(pid)
            names[pid] = comm
        else:
            ready.discard(npid)
            if state.startswith("R") and pid != 0:
                ready.add(pid)
            else:
                ready.discard(pid)
            running[cpu] = npid
            names[npid] = comm

    print(f"median steady frame {base:.2f} ms; frames over 1.25x: "
          f"{sum(1 for f in slow if f[4] in ('during', 'took-up'))} of "
          f"{sum(1 for f in frames if f[4] in ('during', 'took-up'))} during a refactorization, "
          f"{sum(1 for f in slow if f[4] == 'steady')} of "
          f"{sum(1 for f in frames if f[4] == 'steady')} without one")
    causes = defaultdict(lambda: defaultdict(int))
    for n, _, _, ms, kind, solve in slow:
        others, idle = lost.get(n, ({}, [0.0, 0.0]))
        excess = ms - base
        other_ms = 1e3 * sum(others.values())
        idle_ms = 1e3 * idle[0]
        if other_ms >= excess / 2 and other_ms >= idle_ms:
            top = sorted(others.items(), key=lambda x: -x[1])[:3]
            cause = "other processes"
            detail = ", ".join(f"{name} {1e3 * v:.1f} ms" for name, v in top)
        elif idle_ms >= excess / 2:
            cause = "a core idle while a bench thread waited"
            detail = f"{idle_ms:.1f} ms"
        else:
            cause = "slower work"
            detail = (f"others {other_ms:.1f} ms, a core idle while a thread waited {idle_ms:.1f} ms, "
                      f"with nothing ready {1e3 * idle[1]:.1f} ms")
        group = "during" if kind in ("during", "took-up") else kind
        causes[group][cause] += 1
        print(f"  frame {n} ({kind}; {solve}): {ms:.1f} ms, {ms / base:.2f}x, {excess:.1f} ms over: "
              f"{cause} ({detail})")
    for group, counts in causes.items():
        print(f"  {group}: " + ", ".join(f"{c} {cause}" for cause, c in counts.items()))


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
