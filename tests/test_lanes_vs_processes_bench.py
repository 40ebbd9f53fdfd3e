"""benchmarks/lanes_vs_processes.py at the tests' sizes: the procedure (arms, barrier, JSON), not the figures."""
import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_both_arms_time_the_same_work_with_the_workers_started_together(tmp_path):
    out = tmp_path / "ab.json"
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    r = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "lanes_vs_processes.py"), "--lanes", "4",
                        "--procs", "2", "--epochs", "3", "--small", "--out", str(out)],
                       capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    last = json.loads(r.stdout.strip().splitlines()[-1])
    assert last == json.loads(out.read_text())
    assert (last["a"]["procs"], last["a"]["lanes_each"]) == (1, 4) and (last["b"]["procs"], last["b"]["lanes_each"]) == (2, 2)
    assert last["one_small_batch_alone"]["lanes_each"] == 2 and len(last["b"]["worker_s"]) == 2
    # the barrier: B's workers start their timed chunks together, after both compiled
    assert last["b"]["start_spread_s"] < 0.5 and all(c > 0 for c in last["b"]["compile_s"])
    assert last["epoch_s_a"] > 0 and last["epoch_s_b"] > 0 and last["b_over_a"] == round(last["b"]["wall_s"] / last["a"]["wall_s"], 3)
    bad = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "lanes_vs_processes.py"), "--lanes", "5",
                          "--procs", "2"], capture_output=True, text=True, env=env, timeout=60)
    assert bad.returncode != 0 and "not a multiple" in bad.stderr
