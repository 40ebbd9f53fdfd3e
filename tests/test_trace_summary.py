"""benchmarks/trace_summary.py: busy/idle time and per-kernel sums from a Perfetto trace."""

import gzip
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks"))
import trace_summary  # noqa: E402


def test_covered_is_the_union_of_intervals():
    assert trace_summary.covered([(0, 2), (1, 3), (5, 6)]) == 4.0
    assert trace_summary.covered([(0, 10), (2, 3)]) == 10.0
    assert trace_summary.covered([]) == 0.0


def test_summary_of_a_small_gpu_trace(tmp_path):
    ev = [{"ph": "M", "pid": 1, "name": "process_name", "args": {"name": "/device:GPU:0"}},
          {"ph": "X", "pid": 1, "tid": 7, "ts": 0.0, "dur": 100.0, "name": "fusion.1"},
          {"ph": "X", "pid": 1, "tid": 7, "ts": 300.0, "dur": 50.0, "name": "fusion.2"},
          {"ph": "X", "pid": 1, "tid": 7, "ts": 400.0, "dur": 600.0, "name": "gemm.3"}]
    d = tmp_path / "plugins" / "profile" / "x"
    d.mkdir(parents=True)
    with gzip.open(d / "perfetto_trace.json.gz", "wt") as f:
        json.dump({"traceEvents": ev}, f)
    s = trace_summary.summarise(trace_summary.load_events(str(tmp_path)), epochs=2)["/device:GPU:0"]
    assert s["span_ms"] == 1.0 and s["busy_ms"] == 0.75 and s["idle_ms"] == 0.25
    assert s["events"] == 3 and s["events_per_epoch"] == 1.5
    assert s["top_grouped_ms"] == {"gemm": [0.6, 1], "fusion": [0.15, 2]}
