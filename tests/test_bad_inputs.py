"""The CLI meets bad input with one clear line, exit code 2, and writes nothing;
numerical faults stop the run naming the quantity; SIGINT keeps a checkpoint."""

import os
import signal
import subprocess
import time

import numpy as np
import pytest

from fakes import make_fake_assets
from test_train_cli import cli_env, train_cmd


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    return make_fake_assets(str(tmp_path_factory.mktemp("bad_assets")))


def run_cli(args, env):
    return subprocess.run(args, env=env, capture_output=True, text=True, timeout=600)


def assert_user_error(p, needle, run_dir):
    assert p.returncode == 2, (p.returncode, p.stderr[-2000:])
    assert needle in p.stderr, p.stderr[-2000:]
    assert "Traceback" not in p.stderr
    assert not os.path.exists(run_dir), "a rejected run must write nothing"


@pytest.mark.parametrize("flag,value", [("--env", "ant"), ("--algo", "gail"), ("--preset", "huge"),
                                        ("--start-states", "everywhere")])
def test_unknown_choices(assets, tmp_path, flag, value):
    run_dir = str(tmp_path / "run")
    p = run_cli(train_cmd(assets, run_dir, flag, value), cli_env(assets, str(tmp_path)))
    assert p.returncode == 2 and value in p.stderr and not os.path.exists(run_dir)


def test_dataset_of_another_env(assets, tmp_path):
    from mboil_jax.data.generate import collect
    from mboil_jax.data import save_dataset

    ds = collect("halfcheetah", lambda o, r: r.uniform(-1, 1, (len(o), 6)), 2000, np.random.default_rng(0), num_envs=2)
    path = str(tmp_path / "cheetah.npz")
    save_dataset(path, ds, {"env": "halfcheetah", "kind": "n"})
    run_dir = str(tmp_path / "run")
    p = run_cli(train_cmd(assets, run_dir, "--behaviour-data", path), cli_env(assets, str(tmp_path)))
    assert_user_error(p, "cheetah.npz", run_dir)


def test_missing_corrupt_and_nan_datasets(assets, tmp_path):
    env = cli_env(assets, str(tmp_path))
    run_dir = str(tmp_path / "run")
    p = run_cli(train_cmd(assets, run_dir, "--expert-data", str(tmp_path / "nope.npz")), env)
    assert_user_error(p, "not found", run_dir)
    bad = tmp_path / "corrupt.npz"
    bad.write_bytes(b"PK\x03\x04 not really a zip")
    p = run_cli(train_cmd(assets, run_dir, "--expert-data", str(bad)), env)
    assert_user_error(p, "readable .npz", run_dir)
    with np.load(assets["expert"]) as f:
        arrays = {k: f[k] for k in f.files}
    arrays["observations"] = arrays["observations"].copy()
    arrays["observations"][3, 2] = np.nan
    nan_path = str(tmp_path / "nan.npz")
    np.savez(nan_path, **arrays)
    p = run_cli(train_cmd(assets, run_dir, "--expert-data", nan_path), env)
    assert_user_error(p, "field 'observations'", run_dir)
    assert "NaN/Inf at row 3" in p.stderr


def test_numerical_fault_stops_with_quantity_and_epoch(assets, tmp_path):
    run_dir = str(tmp_path / "run")
    p = run_cli(train_cmd(assets, run_dir, "--penalty-coef", "1e30", "--epochs", "4"), cli_env(assets, str(tmp_path)))
    assert p.returncode == 3, p.stderr[-2000:]
    assert "numerical fault: non-finite" in p.stderr and "at epoch" in p.stderr
    assert not os.path.exists(os.path.join(run_dir, "summary.json"))


def test_sigint_saves_checkpoint_and_exits_cleanly(assets, tmp_path):
    run_dir = str(tmp_path / "run")
    # far more epochs than can finish before the signal: the run is interrupted, never done
    proc = subprocess.Popen(train_cmd(assets, run_dir, "--epochs", "1000000"), env=cli_env(assets, str(tmp_path)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ck = os.path.join(run_dir, "checkpoints")
    deadline = time.time() + 600
    while not (os.path.isdir(ck) and any(d.isdigit() for d in os.listdir(ck))) and time.time() < deadline:
        assert proc.poll() is None, proc.communicate()[1][-2000:]
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err[-2000:]
    assert "continue with --resume" in out and "Traceback" not in err
    assert os.listdir(os.path.join(run_dir, "checkpoints"))
