"""Summarise a JAX profiler trace (``perfetto_trace.json.gz`` under a ``jax.profiler.trace``
log dir, e.g. from ``benchmarks/epoch_time.py --trace DIR``): per device process, the
span of its events, the time covered by at least one event (busy), the idle rest, the
event count and the events with the most total time, grouped by name with the
trailing ``.N`` of HLO names dropped (``fusion.12`` -> ``fusion``) and, separately, by full
name. On a GPU the device process is ``/device:GPU:0``; its idle time is what the host and
the loop control (``while`` conditions copied back to the host) cost between kernels.

    python benchmarks/trace_summary.py DIR [--top 25] [--epochs 3]

Last line: JSON.
"""

from __future__ import annotations

import argparse
import glob
import gzip
import json
import os
import re
from collections import defaultdict


def load_events(log_dir: str) -> list[dict]:
    files = sorted(glob.glob(os.path.join(log_dir, "**", "perfetto_trace.json.gz"), recursive=True))
    if not files:
        raise SystemExit(f"{log_dir}: no perfetto_trace.json.gz under it (write one with jax.profiler.trace(..., create_perfetto_trace=True))")
    with gzip.open(files[-1]) as f:
        d = json.load(f)
    return d["traceEvents"] if isinstance(d, dict) else d


def covered(intervals: list[tuple[float, float]]) -> float:
    """Length of the union of ``[start, end)`` intervals."""
    total, end = 0.0, float("-inf")
    for s, e in sorted(intervals):
        if s > end:
            total += e - s
            end = e
        elif e > end:
            total += e - end
            end = e
    return total


def summarise(events: list[dict], top: int = 25, epochs: int = 1) -> dict:
    names = {e["pid"]: e["args"]["name"] for e in events if e.get("ph") == "M" and e.get("name") == "process_name"}
    by_pid = defaultdict(list)
    for e in events:
        if e.get("ph") == "X" and not e["name"].startswith("end: "):
            by_pid[e["pid"]].append(e)
    out = {}
    for pid, evs in by_pid.items():
        pname = names.get(pid, str(pid))
        if not (pname.startswith("/device:") or pname.startswith("/host:CPU")):
            continue
        t0 = min(e["ts"] for e in evs)
        t1 = max(e["ts"] + e["dur"] for e in evs)
        # on the host, only XLA's executor threads are kernels; the python thread is not
        kern = [e for e in evs if "hlo_op" in e.get("args", {})] if pname.startswith("/host:") else evs
        if not kern:
            continue
        busy = covered([(e["ts"], e["ts"] + e["dur"]) for e in kern])
        grouped, full = defaultdict(float), defaultdict(float)
        counts = defaultdict(int)
        for e in kern:
            g = re.sub(r"\.\d+$", "", e["name"])
            grouped[g] += e["dur"]
            counts[g] += 1
            full[e["name"]] += e["dur"]
        span = t1 - t0
        out[pname] = {
            "span_ms": round(span / 1e3, 3),
            "busy_ms": round(busy / 1e3, 3),
            "idle_ms": round((span - busy) / 1e3, 3),
            "events": len(kern),
            "events_per_epoch": round(len(kern) / epochs, 1),
            "top_grouped_ms": {k: [round(v / 1e3, 3), counts[k]] for k, v in sorted(grouped.items(), key=lambda kv: -kv[1])[:top]},
            "top_ops_ms": {k: round(v / 1e3, 3) for k, v in sorted(full.items(), key=lambda kv: -kv[1])[:top]},
        }
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("log_dir")
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--epochs", type=int, default=3, help="epochs in the traced chunk (for per-epoch counts)")
    args = ap.parse_args()
    s = summarise(load_events(args.log_dir), args.top, args.epochs)
    for p, v in s.items():
        print(f"{p}: span {v['span_ms']} ms, busy {v['busy_ms']} ms, idle {v['idle_ms']} ms, {v['events']} events")
        for k, (ms, n) in v["top_grouped_ms"].items():
            print(f"  {ms:10.3f} ms  {n:6d}x  {k}")
    print(json.dumps(s))


if __name__ == "__main__":
    main()
