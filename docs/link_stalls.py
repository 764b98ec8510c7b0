"""Who holds the CPUs while `smad bench lossy` runs: real-time threads, or the hypervisor.

    python docs/link_stalls.py /tmp/stalls.jsonl &      # then run the bench; stop this with Ctrl-C / kill
    python docs/link_stalls.py --summary /tmp/stalls.jsonl

Two things are recorded, one JSON line each (docs/degraded-periods.md, "What ended the earlier runs"):

- every second, each SCHED_FIFO / SCHED_RR thread on the machine that used more than 3 % of a CPU in that
  second (pid, tid, priority, CPU fraction), and their sum. A thread that spins shows as ~1.0; the kernel's
  RT throttling (sched_rt_runtime_us, 950 ms a second per CPU) needs ~0.95 of one CPU;
- a probe thread per CPU, pinned, at SCHED_FIFO 70, waking every 1 ms: a wake-up more than 15 ms late is
  logged with the steal time /proc/stat counted for that CPU meanwhile. RT throttling stalls the probe
  without steal; a hypervisor that does not run the VM stalls every CPU at once, with steal.

It needs CAP_SYS_NICE for the probes (without it they run at normal priority and measure the load instead).
"""

from __future__ import annotations

import collections
import contextlib
import json
import os
import sys
import threading
import time
from typing import Any, TextIO

_TICK = os.sysconf("SC_CLK_TCK")
_LATE_MS = 15.0


def _steal_ticks(cpu: int) -> int:
    with open("/proc/stat") as f:
        for line in f:
            if line.startswith(f"cpu{cpu} "):
                return int(line.split()[8])
    return 0


def _probe(cpu: int, out: TextIO, lock: threading.Lock) -> None:
    os.sched_setaffinity(0, {cpu})
    with contextlib.suppress(OSError):
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(70))
    last = t_check = time.monotonic_ns()
    steal = _steal_ticks(cpu)
    while True:
        time.sleep(0.001)
        now = time.monotonic_ns()
        gap_ms = (now - last) / 1e6
        if gap_ms > _LATE_MS:
            s2 = _steal_ticks(cpu)
            with lock:
                out.write(json.dumps({"kind": "probe_late", "wall": time.strftime("%H:%M:%S"), "cpu": cpu,
                                      "late_ms": round(gap_ms, 1), "steal_ms": (s2 - steal) * 1000 // _TICK,
                                      "steal_window_ms": round((now - t_check) / 1e6)}) + "\n")
                out.flush()
            steal, t_check = s2, now
        elif now - t_check > 200_000_000:
            steal, t_check = _steal_ticks(cpu), now
        last = now


def _rt_threads() -> dict[tuple[int, int], tuple[str, int, float]]:
    """(pid, tid) -> (comm, rt priority, CPU seconds) of every SCHED_FIFO / SCHED_RR thread."""
    found: dict[tuple[int, int], tuple[str, int, float]] = {}
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            tids = os.listdir(f"/proc/{pid}/task")
        except OSError:
            continue
        for tid in tids:
            try:
                with open(f"/proc/{pid}/task/{tid}/stat") as f:
                    stat = f.read()
            except OSError:
                continue
            rp = stat.rfind(")")
            fields = stat[rp + 2:].split()
            if int(fields[38]) not in (1, 2):       # policy: SCHED_FIFO, SCHED_RR
                continue
            cpu_s = (int(fields[11]) + int(fields[12])) / _TICK
            found[(int(pid), int(tid))] = (stat[stat.find("(") + 1:rp], int(fields[37]), cpu_s)
    return found


def record(path: str) -> None:
    lock = threading.Lock()
    with open(path, "a") as out:
        for cpu in sorted(os.sched_getaffinity(0)):
            threading.Thread(target=_probe, args=(cpu, out, lock), daemon=True).start()
        last = _rt_threads()
        while True:
            t0 = time.monotonic()
            time.sleep(1.0)
            now = _rt_threads()
            rows = []
            for key, (comm, prio, cpu_s) in now.items():
                if key in last:
                    frac = (cpu_s - last[key][2]) / (time.monotonic() - t0)
                    if frac > 0.03:
                        rows.append([key[0], key[1], comm, prio, round(frac, 2)])
            last = now
            rows.sort(key=lambda r: -r[-1])
            with lock:
                out.write(json.dumps({"kind": "rt_second", "wall": time.strftime("%H:%M:%S"),
                                      "rt_sum": round(sum(r[-1] for r in rows), 2), "threads": rows[:12]}) + "\n")
                out.flush()


def summary(path: str, t_from: str = "", t_to: str = "~") -> dict[str, Any]:
    seconds = 0
    busiest: dict[tuple[int, int, int], float] = collections.defaultdict(float)
    rt_sum_max = 0.0
    late: list[dict[str, Any]] = []
    with open(path) as f:
        for line in f:
            e = json.loads(line)
            if not t_from <= e["wall"] <= t_to:
                continue
            if e["kind"] == "rt_second":
                seconds += 1
                rt_sum_max = max(rt_sum_max, e["rt_sum"])
                for pid, tid, _comm, prio, frac in e["threads"]:
                    busiest[(pid, tid, prio)] = max(busiest[(pid, tid, prio)], frac)
            else:
                late.append(e)
    top = sorted(busiest.items(), key=lambda kv: -kv[1])[:6]
    return {"seconds": seconds, "rt_cpu_sum_max": rt_sum_max,
            "busiest_rt_threads_max_1s": [{"pid": k[0], "tid": k[1], "prio": k[2], "cpu": v} for k, v in top],
            "probe_late_count": len(late), "probe_late_max_ms": max((e["late_ms"] for e in late), default=0.0),
            "probe_late_with_steal": sum(1 for e in late if e["steal_ms"] > 0)}


if __name__ == "__main__":
    if len(sys.argv) >= 3 and sys.argv[1] == "--summary":
        print(json.dumps(summary(*sys.argv[2:5])))
    elif len(sys.argv) == 2:
        record(sys.argv[1])
    else:
        sys.exit(__doc__)
