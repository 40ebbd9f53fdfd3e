"""benchmarks/finetune_lanes.py runs end to end and prints its JSON figures last."""

import json
import math
import os
import subprocess
import sys

BENCH = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks", "finetune_lanes.py")


def test_finetune_lanes_benchmark_prints_its_figures():
    p = subprocess.run([sys.executable, BENCH, "--lanes", "2", "--rows", "3000", "--own", "100",
                        "--steps", "5", "--epochs", "1", "--obs", "4", "--act", "2"],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert set(out) == {"one_lane_epoch_s", "lanes_epoch_s", "lanes", "speedup", "steps", "rows", "own", "device"}
    assert out["lanes"] == 2 and out["device"].startswith("cpu")
    assert all(math.isfinite(out[k]) for k in ("one_lane_epoch_s", "lanes_epoch_s", "speedup"))  # (timings: noise at this size)
