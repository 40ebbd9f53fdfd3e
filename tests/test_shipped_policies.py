"""The policies shipped in the package: manifest complete, files present, and the expert
re-measured in the true env (C MuJoCo) matches its manifest."""

import os

import numpy as np
import pytest

from mboil_jax.expert.policies import ASSET_DIR, load_manifest, load_policy_file
from mboil_jax.experts import evaluate_policy

SHIPPED = sorted(e for e in ("hopper", "halfcheetah", "walker2d")
                 if os.path.exists(os.path.join(ASSET_DIR, e, "manifest.json")))


def test_hopper_is_shipped():
    assert "hopper" in SHIPPED


@pytest.mark.parametrize("env", SHIPPED)
def test_manifest_lists_existing_files_in_training_order(env):
    man = load_manifest(env)
    for key in ("algorithm", "env", "hyperparameters", "expert", "random", "learning_curve", "expert_mode", "commit"):
        assert key in man, key
    assert man["env"] == env
    assert os.path.exists(os.path.join(ASSET_DIR, env, man["expert"]["file"]))
    steps = [c["env_steps"] for c in man["learning_curve"]]
    assert steps == sorted(steps) and len(steps) >= 10
    for c in man["learning_curve"]:
        assert os.path.exists(os.path.join(ASSET_DIR, env, c["file"]))
    assert man["expert"]["return_mean"] > man["random"]["return_mean"]


@pytest.mark.parametrize("env", SHIPPED)
def test_expert_return_matches_manifest(env):
    man = load_manifest(env)
    expert = load_policy_file(env, man["expert"]["file"])
    returns, lengths = evaluate_policy(env, expert, episodes=3, seed=2024)
    ref, std = man["expert"]["return_mean"], man["expert"]["return_std"]
    assert abs(np.mean(returns) - ref) <= max(3 * std, 0.03 * abs(ref)), (returns, ref, std)


def test_generated_datasets_do_not_depend_on_the_process_blas_threads(tmp_path):
    """The 50 sampled walker2d expert episodes, built in processes started with 1 and with 2 BLAS
    threads, are the same arrays (without ``generate.BLAS_THREADS`` they differed: OpenBLAS splits
    the 50-row products over 2 threads, and MuJoCo's chaos turns the rounding into other episodes)."""
    import json
    import subprocess
    import sys

    code = ("import sys, json; from mboil_jax.data.generate import generate; "
            "ds = generate('walker2d', 'expert', progress=False); print(json.dumps(ds.checksum()))")
    sums = []
    for t in ("1", "2"):
        env = dict(os.environ, OMP_NUM_THREADS=t, OPENBLAS_NUM_THREADS=t, JAX_PLATFORMS="cpu")
        p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-2000:]
        sums.append(json.loads(p.stdout.strip().splitlines()[-1]))
    assert sums[0] == sums[1]
