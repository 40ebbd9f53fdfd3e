"""benchmarks/seed_sharding.py on 2 forced host devices: it shards the seeds over both,
its JSON carries the figures the multi-GPU record needs, and seed i's parameters in the
sharded run equal the one-device run's."""

import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_seed_sharding_benchmark_on_two_host_devices_matches_one_device():
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
                        " --xla_cpu_enable_concurrency_optimized_scheduler=false").strip()
    p = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "seed_sharding.py"), "--seeds-per-device", "2",
                        "--rollouts", "64", "--epochs", "1", "--reps", "1"],
                       env=env, capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["devices_used"] == 2 and len(out["devices"]) == 2 and out["precision"] == "highest"
    assert out["epochs_compared"] == 3
    for k in ("epoch_s_one_device", "epoch_s_sharded", "seed_epochs_per_s_one_device", "seed_epochs_per_s_sharded",
              "scaling_efficiency"):
        assert out[k] > 0, k
    assert out["max_param_diff"] <= 1e-5
