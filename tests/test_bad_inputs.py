"""The CLI meets bad input with one clear line, exit code 2, and writes nothing;
numerical faults stop the run naming the quantity; SIGINT keeps a checkpoint."""

import json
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
    from mboil_jax.data import save_dataset
    from mboil_jax.data.generate import collect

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


def _cli_tables():
    from mboil_jax import diagnose, experts
    from mboil_jax.data import __main__ as data_cli
    from mboil_jax.run import config, evaluate

    return [(config.TrainConfig, config.TRAIN_RANGES), (data_cli.MakeArgs, data_cli.MAKE_RANGES),
            (data_cli.ImportArgs, data_cli.IMPORT_RANGES), (experts.TrainArgs, experts.TRAIN_ARGS_RANGES),
            (experts.ShipArgs, experts.SHIP_ARGS_RANGES), (experts.EvaluateArgs, experts.EVALUATE_ARGS_RANGES),
            (evaluate.EvaluateArgs, evaluate.EVALUATE_RANGES), (diagnose.DiagnoseArgs, diagnose.DIAGNOSE_RANGES)]


def test_every_numeric_cli_field_has_a_range():
    """A numeric field added to a CLI without a range in its table fails here."""
    from mboil_jax.util.validation import numeric_fields

    for cls, ranges in _cli_tables():
        assert set(numeric_fields(cls)) == set(ranges), (cls.__name__, set(numeric_fields(cls)) ^ set(ranges))


@pytest.mark.parametrize("field,value", [("penalty_coef", -1.0), ("penalty_coef", float("nan")), ("bc_coef", float("inf")),
                                         ("disc_clip", 0.0), ("epochs", 0), ("seeds", (0, -2)), ("policy_std", -0.1),
                                         ("model_logvar_min", 0.5), ("model_min_steps_per_epoch", -1),
                                         ("behaviour_size", 999), ("rollouts", 2.5)])
def test_train_config_rejects_out_of_range_values(field, value):
    import dataclasses

    from mboil_jax.errors import UserError
    from mboil_jax.run.config import TrainConfig
    from mboil_jax.run.inputs import validate

    cfg = dataclasses.replace(TrainConfig(), **{field: value}).resolved()
    with pytest.raises(UserError, match="--" + field.replace("_", "-")):
        validate(cfg)
    validate(TrainConfig().resolved())  # the defaults pass


@pytest.mark.parametrize("argv,needle", [(["make", "--size", "0"], "--size must be >= 1"),
                                         (["make", "--seed", "-3"], "--seed must be >= 0")])
def test_data_cli_rejects_bad_numbers(argv, needle, capsys, tmp_path):
    from mboil_jax.data.__main__ import main

    with pytest.raises(SystemExit) as e:
        main(argv + ["--data-dir", str(tmp_path)])
    assert e.value.code == 2 and needle in capsys.readouterr().err
    assert not os.listdir(tmp_path)


@pytest.mark.parametrize("module,argv,needle", [
    ("mboil_jax.experts", ["train", "--steps", "0"], "--steps must be >= 1"),
    ("mboil_jax.experts", ["ship", "--curve-max-score", "nan"], "--curve-max-score must be"),
    ("mboil_jax.evaluate", ["--run-dir", "x", "--episodes", "0"], "--episodes must be >= 1"),
    ("mboil_jax.diagnose", ["--env", "hopper", "--n", "0"], "--n must be >= 2"),
])
def test_other_clis_reject_bad_numbers(module, argv, needle, capsys):
    import importlib

    with pytest.raises(SystemExit) as e:
        importlib.import_module(module).main(argv)
    assert e.value.code == 2 and needle in capsys.readouterr().err


def test_a_second_process_on_a_run_directory_exits_2_naming_the_first(assets, tmp_path):
    import json
    import socket
    import sys

    run_dir = str(tmp_path / "run")
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time\nfrom mboil_jax.run.rundir import RunDirLock\n"
                               f"with RunDirLock([{run_dir!r}]):\n    print('held', flush=True)\n    time.sleep(120)"],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        p = run_cli(train_cmd(assets, run_dir), cli_env(assets, str(tmp_path)))
        assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr[-2000:]
        assert f"pid {holder.pid} on {socket.gethostname()}" in p.stderr and "in use by another process" in p.stderr
        owner = json.load(open(os.path.join(run_dir, ".lock")))
        assert owner["pid"] == holder.pid  # the first process's lock is untouched
        assert os.listdir(run_dir) == [".lock"]  # and the second wrote nothing
    finally:
        holder.kill()
        holder.wait()


def test_a_stale_lock_is_taken_over_with_a_warning_and_released(tmp_path):
    import json
    import socket
    import sys

    from mboil_jax.run.rundir import RunDirLock

    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    d = tmp_path / "run"
    d.mkdir()
    (d / ".lock").write_text(json.dumps({"pid": gone.pid, "host": socket.gethostname(), "started": "earlier"}))
    said = []
    with RunDirLock([str(d)], warn=said.append):
        assert json.load(open(d / ".lock"))["pid"] == os.getpid()
    assert said and "stale lock" in said[0] and str(gone.pid) in said[0]
    assert not (d / ".lock").exists() and d.exists()  # released; the directory existed before, so it stays
    new = tmp_path / "new"
    with RunDirLock([str(new)]):
        assert new.exists()
    assert not new.exists()  # created by the lock and left empty: removed


def test_two_processes_building_the_same_dataset_end_with_one_valid_file(tmp_path):
    import sys

    from mboil_jax.data import load_dataset

    cmd = [sys.executable, "-m", "mboil_jax.data", "make", "--env", "hopper", "--kind", "n", "--size", "4000",
           "--data-dir", str(tmp_path)]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-1000:] for o in outs]
    files = sorted(os.listdir(tmp_path))
    assert files == ["hopper_n_4000_seed0_g2.npz", "hopper_n_4000_seed0_g2.npz.json"], files  # no temporary leftovers
    ds = load_dataset(str(tmp_path / files[0]), env="hopper")
    assert len(ds) == 4000



def test_a_run_started_before_a_config_field_existed_resumes_only_at_that_fields_default(tmp_path):
    """rundir.prepare with the config's defaults: a stored identity lacking a field (added since the
    run started) counts as that field's default, so --resume goes on at the default and is refused
    with the field named where the new run sets it otherwise; a changed existing field is still
    refused."""
    from mboil_jax.errors import UserError
    from mboil_jax.run import rundir
    from mboil_jax.run.config import TrainConfig

    cfg = TrainConfig(algo="advil", preset="paper")
    old = cfg.identity()
    del old["true_env_sim"]
    d = tmp_path / "run"
    d.mkdir()
    (d / "config.json").write_text(json.dumps(old))
    defaults = TrainConfig.identity_defaults()
    rundir.prepare(str(d), "config.json", cfg.identity(), True, False, defaults)  # resumes
    with pytest.raises(UserError, match="true_env_sim"):
        rundir.prepare(str(d), "config.json", TrainConfig(algo="advil", preset="paper", true_env_sim="mjx").identity(),
                       True, False, defaults)
    with pytest.raises(UserError, match="different config"):
        rundir.prepare(str(d), "config.json", cfg.identity(), True, False)  # without the defaults: refused
    with pytest.raises(UserError, match="horizon"):
        rundir.prepare(str(d), "config.json", TrainConfig(algo="advil", preset="paper", horizon=5).identity(),
                       True, False, defaults)
