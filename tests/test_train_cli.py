"""The real CLI end to end on tiny synthetic data: smoke run, kill-and-resume, bad input."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from fakes import make_fake_assets

TINY = ["--rollouts", "128", "--epochs", "6", "--chunk-epochs", "2", "--model-max-epochs", "2",
        "--model-steps-per-epoch", "10", "--eval-episodes", "2", "--final-eval-episodes", "2", "--bc-steps", "20",
        "--seeds", "0", "1", "--expert-trajs", "2", "--no-progress"]


@pytest.fixture(scope="session")
def assets(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("assets"))
    return make_fake_assets(root)


def cli_env(assets, tmp):
    env = dict(os.environ)
    env.update(MBOIL_POLICY_DIR=assets["policy_root"], MBOIL_CACHE=os.path.join(tmp, "cache"), JAX_PLATFORMS="cpu",
               XLA_FLAGS="--xla_cpu_enable_concurrency_optimized_scheduler=false")
    return env


def train_cmd(assets, run_dir, *extra):
    """The tiny command; flags in ``extra`` replace the same flags of TINY."""
    flags = set(a for a in extra if a.startswith("--"))
    base, skip = [], False
    for i, a in enumerate(TINY):
        if a.startswith("--"):
            skip = a in flags
        if not skip:
            base.append(a)
    return [sys.executable, "-m", "mboil_jax.train", "--expert-data", assets["expert"], "--behaviour-data",
            assets["behaviour"], "--run-dir", run_dir, *base, *extra]


def run_together(jobs, timeout=900):
    """Runs the independent (command, env) jobs as concurrent subprocesses (their XLA
    compilation is mostly single-threaded, so two fill a 2-core CPU); returns their
    CompletedProcess results in order. Output goes to files, so no job stalls on a full pipe
    while another is waited on; a job still running when one fails its timeout is killed."""
    import tempfile

    with tempfile.TemporaryDirectory() as logs:
        files = [(open(os.path.join(logs, f"{i}.out"), "w+"), open(os.path.join(logs, f"{i}.err"), "w+"))
                 for i in range(len(jobs))]
        procs = [subprocess.Popen(cmd, env=env, stdout=o, stderr=e, text=True) for (cmd, env), (o, e) in zip(jobs, files)]
        try:
            for proc in procs:
                proc.wait(timeout=timeout)
        finally:
            for proc in procs:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
        out = []
        for (cmd, _), proc, (o, e) in zip(jobs, procs, files):
            o.seek(0), e.seek(0)
            out.append(subprocess.CompletedProcess(cmd, proc.returncode, o.read(), e.read()))
            o.close(), e.close()
        return out


@pytest.fixture(scope="session")
def uninterrupted(assets, tmp_path_factory):
    tmp = str(tmp_path_factory.mktemp("runA"))
    run_dir = os.path.join(tmp, "run")
    p = subprocess.run(train_cmd(assets, run_dir), env=cli_env(assets, tmp), capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    return run_dir, p.stdout, tmp


def test_summary_keeps_the_whole_evaluation_curve(assets, tmp_path):
    """An evaluation after every epoch of six: the summary keeps all six (training_length reads
    the gain from epoch 1000 to the end from it), the same as evals.json."""
    run_dir = str(tmp_path / "run")
    p = subprocess.run(train_cmd(assets, run_dir, "--chunk-epochs", "1", "--seeds", "0"),
                       env=cli_env(assets, str(tmp_path)), capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    s = json.load(open(os.path.join(run_dir, "summary.json")))
    curve = json.load(open(os.path.join(run_dir, "evals.json")))
    assert [e["epoch"] for e in curve] == [1, 2, 3, 4, 5, 6]
    assert s["results"]["alg2"]["evals"] == curve


def test_cli_smoke_run_writes_summary_logs_and_table(uninterrupted):
    run_dir, out, _ = uninterrupted
    with open(os.path.join(run_dir, "summary.json")) as f:
        s = json.load(f)
    for k in ("algo", "env", "behaviour", "expert_trajs", "seeds", "scores", "mean", "std", "wall_s", "device"):
        assert k in s
    assert s["algo"] == "alg2" and s["seeds"] == [0, 1] and len(s["scores"]) == 2
    assert np.all(np.isfinite(s["scores"])) and np.all(np.isfinite(s["results"]["bc"]["scores"]))
    assert "mean+-std" in out and "bc" in out
    # where the wall time went: disjoint phases that add up to wall_s
    ph = s["wall_phases_s"]
    assert sorted(ph) == ["bc", "data", "final_eval", "method_rest", "of_which_chunk_evals", "prepare", "setup",
                          "train_loop"]
    assert all(v >= 0 for v in ph.values()) and 0 < ph["of_which_chunk_evals"] <= ph["train_loop"]
    assert ph["bc"] > 0 and ph["prepare"] > 0 and ph["train_loop"] > 0
    assert abs(sum(v for k, v in ph.items() if k != "of_which_chunk_evals") - s["wall_s"]) <= 0.5, (ph, s["wall_s"])
    rows = open(os.path.join(run_dir, "metrics.csv")).read().splitlines()
    assert len(rows) == 1 + 6 * 2  # header + epochs x seeds
    assert any(f.startswith("events") for f in os.listdir(os.path.join(run_dir, "tb")))
    assert sorted(os.listdir(os.path.join(run_dir, "checkpoints"))) == ["4", "6"]
    # T_l: one shared fit on the behaviour data, fine-tuned per seed's expert subset
    fits = s["results"]["alg2"]["model_fits"]
    assert len(fits) == 2 and fits[0]["shared_fit"]["tag"] == fits[1]["shared_fit"]["tag"]
    # and which machine ran each fit's epochs (a fit resumed elsewhere lists both)
    for f in fits + [fits[0]["shared_fit"]]:
        assert [g["epochs"] for g in f["fit_segments"]] == [[0, f["epochs"]]] and f["fit_segments"][0]["device"] == s["device"]
    assert "shared fit on the behaviour data" in out
    # the penalty is lambda * U / U_ref, U_ref measured per lane on its model's training data
    assert s["penalty_scale"] == "data" and s["penalty_coef"] == 0.05
    assert all(np.isfinite(f["penalty_ref"]) and f["penalty_ref"] > 0 for f in fits)
    assert "penalty: U_ref" in out
    # scores: expert = the mean return of the expert dataset's complete episodes; D4RL's scale beside
    from mboil_jax.data import load_dataset
    from mboil_jax.data.generate import episode_returns
    from mboil_jax.run.evaluate import D4RL_REF

    ref = s["reference_returns"]
    exp_rets = episode_returns(load_dataset(s["expert_data"]))
    if len(exp_rets) and exp_rets.mean() > ref["random"]:
        assert ref["expert"] == pytest.approx(float(exp_rets.mean())) and s["expert_data"] in ref["expert_source"]
    else:
        assert ref["expert"] == ref["manifest_expert"] and "manifest" in ref["expert_source"]
    for res in s["results"].values():
        np.testing.assert_allclose(res["scores"], (np.asarray(res["returns"]) - ref["random"])
                                   / (ref["expert"] - ref["random"]), rtol=1e-6)
        lo, hi = D4RL_REF[s["env"]]
        np.testing.assert_allclose(res["d4rl_scores"], (np.asarray(res["returns"]) - lo) / (hi - lo), rtol=1e-6)


def _final_params(run_dir):
    import orbax.checkpoint as ocp

    ck = ocp.StandardCheckpointer()
    tree = ck.restore(os.path.join(os.path.abspath(run_dir), "checkpoints", "6", "default"))
    import jax

    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def test_sigkill_then_resume_matches_uninterrupted_run(assets, uninterrupted, tmp_path):
    run_a, _, _ = uninterrupted
    tmp = str(tmp_path)
    run_b = os.path.join(tmp, "run")
    env = cli_env(assets, tmp)
    proc = subprocess.Popen(train_cmd(assets, run_b), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ck = os.path.join(run_b, "checkpoints", "2")
    deadline = time.time() + 600
    while not os.path.isdir(ck) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert proc.poll() is None, "run finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not os.path.exists(os.path.join(run_b, "summary.json"))
    # a save interrupted mid-write (orbax's temporary folder) must never be restored
    half = os.path.join(run_b, "checkpoints", "1000.orbax-checkpoint-tmp-1234567")
    os.makedirs(os.path.join(half, "default"))
    open(os.path.join(half, "default", "garbage"), "w").write("half-written")
    # the resumed process trains with the run's own T_l (run_dir/models), fitting nothing: a
    # refit elsewhere (another machine, any GPU) would not give the same models
    fits_kept = json.load(open(os.path.join(run_b, "model_fits.json")))
    models_cache = os.path.join(tmp, "cache", "datasets", "models")
    assert os.listdir(models_cache)
    import shutil

    shutil.rmtree(models_cache)
    p = subprocess.run(train_cmd(assets, run_b, "--resume"), env=env, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "resumed from" in p.stdout
    assert "with the models this run trained with" in p.stdout and "fine-tuning per expert subset" not in p.stdout
    assert not os.path.exists(models_cache)
    sa = json.load(open(os.path.join(run_a, "summary.json")))
    sb = json.load(open(os.path.join(run_b, "summary.json")))
    assert sb["results"]["alg2"]["model_fits"] == fits_kept
    assert sa["scores"] == sb["scores"]
    assert "at epoch 1000" not in p.stdout
    # which process trained which epochs: contiguous from 0 to the last, the resumed one on this machine
    segs = sb["results"]["alg2"]["train_segments"]
    assert len(segs) == 2 and segs[0]["epochs"][0] == 0 and segs[-1]["epochs"][1] == 6, segs
    assert segs[0]["epochs"][1] == segs[1]["epochs"][0] >= 2 and segs[1]["device"] == sb["device"]
    assert sb["resumed"]["segments"] == 2 and sb["wall_s"] >= sb["results"]["alg2"]["train_loop_wall_s"]
    assert json.load(open(os.path.join(run_b, "train_segments.json"))) == segs
    assert "resumed" not in sa and [g["epochs"] for g in sa["results"]["alg2"]["train_segments"]] == [[0, 6]]
    for x, y in zip(_final_params(run_a), _final_params(run_b)):
        np.testing.assert_array_equal(x, y)
    # determinism: the same config and seeds give identical per-epoch metrics
    assert open(os.path.join(run_a, "metrics.csv")).read() == open(os.path.join(run_b, "metrics.csv")).read()


def test_batch_of_cells_matches_each_cell_run_alone(assets, uninterrupted, tmp_path):
    """mboil_jax.batch runs the cells (2 and 3 expert trajectories, seeds 0 1) as 4 lanes of
    one computation; the 2-trajectory cell (its expert data zero-padded to the 3-trajectory
    lanes' length) must reproduce the cell run alone by mboil_jax.train."""
    import jax

    from mboil_jax.run.load import policy_params

    run_a, _, _ = uninterrupted
    tmp = str(tmp_path)
    dirs = [os.path.join(tmp, "e2"), os.path.join(tmp, "e3")]
    cmd = train_cmd(assets, dirs[0])
    cmd[cmd.index("mboil_jax.train")] = "mboil_jax.batch"
    i = cmd.index("--run-dir")
    cmd[i:i + 2] = ["--run-dirs", *dirs, "--batch-dir", os.path.join(tmp, "batch")]
    i = cmd.index("--expert-trajs")
    cmd[i:i + 2] = ["--expert-trajs", "2", "3"]
    p = subprocess.run(cmd, env=cli_env(assets, tmp), capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "2 cells batched as 4 lanes" in p.stdout
    sa = json.load(open(os.path.join(run_a, "summary.json")))
    s2, s3 = (json.load(open(os.path.join(d, "summary.json"))) for d in dirs)
    assert (s2["expert_trajs"], s3["expert_trajs"]) == (2, 3) and s2["seeds"] == s3["seeds"] == [0, 1]
    assert s2["batch"]["lanes"] == 4 and len(s3["scores"]) == 2 and len(s3["results"]["alg2"]["model_fits"]) == 2
    assert s3["results"]["alg2"]["model_fits"][0]["stop"] is not None
    # the same BC and the same final policy as the cell run alone
    np.testing.assert_allclose(s2["results"]["bc"]["final_train_loss"], sa["results"]["bc"]["final_train_loss"],
                               rtol=1e-5)
    for x, y in zip(jax.tree_util.tree_leaves(policy_params(dirs[0])), jax.tree_util.tree_leaves(policy_params(run_a))):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=2e-5)
    np.testing.assert_allclose(s2["scores"], sa["scores"], atol=1e-3)
    # the 3-trajectory lanes really trained on other data
    p3 = jax.tree_util.tree_leaves(policy_params(dirs[1]))[0]
    assert not np.allclose(np.asarray(p3), np.asarray(jax.tree_util.tree_leaves(policy_params(run_a))[0]), atol=1e-3)
    assert sorted(os.listdir(os.path.join(tmp, "batch", "checkpoints"))) == ["4", "6"]
    rows = open(os.path.join(tmp, "batch", "metrics.csv")).read().splitlines()
    assert len(rows) == 1 + 6 * 4 and rows[1].split(",")[1] == "e2s0"


def test_batch_of_start_modes_matches_each_cell_run_alone(assets, uninterrupted, tmp_path):
    """mboil_jax.batch with two start-state modes (expert, then behaviour; 2 trajectories,
    seeds 0 1) as 4 lanes: the behaviour cell, in lanes 2-3, reproduces the cell run alone by
    mboil_jax.train; the expert-start lanes train on other rollouts; each cell's summary
    names its own mode."""
    import jax

    from mboil_jax.run.load import policy_params

    run_a, _, _ = uninterrupted
    tmp = str(tmp_path)
    dirs = [os.path.join(tmp, "expert"), os.path.join(tmp, "behaviour")]
    cmd = train_cmd(assets, dirs[0], "--start-states", "expert", "behaviour")
    cmd[cmd.index("mboil_jax.train")] = "mboil_jax.batch"
    i = cmd.index("--run-dir")
    cmd[i:i + 2] = ["--run-dirs", *dirs, "--batch-dir", os.path.join(tmp, "batch")]
    p = subprocess.run(cmd, env=cli_env(assets, tmp), capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "2 cells batched as 4 lanes" in p.stdout and "expert starts" in p.stdout
    sa = json.load(open(os.path.join(run_a, "summary.json")))
    se, sb = (json.load(open(os.path.join(d, "summary.json"))) for d in dirs)
    assert (se["start_states"], sb["start_states"]) == ("expert", "behaviour") and sa["start_states"] == "behaviour"
    for x, y in zip(jax.tree_util.tree_leaves(policy_params(dirs[1])), jax.tree_util.tree_leaves(policy_params(run_a))):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=2e-5)
    np.testing.assert_allclose(sb["scores"], sa["scores"], atol=1e-3)
    pe = jax.tree_util.tree_leaves(policy_params(dirs[0]))[0]
    assert not np.allclose(np.asarray(pe), np.asarray(jax.tree_util.tree_leaves(policy_params(run_a))[0]), atol=1e-3)
    rows = open(os.path.join(tmp, "batch", "metrics.csv")).read().splitlines()
    assert rows[1].split(",")[1] == "e2-expert-s0"


def test_existing_run_dir_needs_resume_or_overwrite(assets, uninterrupted):
    run_a, _, tmp = uninterrupted
    env = cli_env(assets, tmp)
    p = subprocess.run(train_cmd(assets, run_a), env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 2 and "--resume" in p.stderr and "Traceback" not in p.stderr
    p = subprocess.run(train_cmd(assets, run_a, "--horizon", "3"), env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 2 and "different config" in p.stderr and "horizon" in p.stderr


def test_resume_on_other_data_is_refused_and_changes_nothing(assets, uninterrupted, tmp_path):
    """A run copied to a machine whose datasets have other bits (same file names) must not go on
    training on them: data.json keeps the checksums the run started on."""
    import shutil

    run_a, _, tmp = uninterrupted
    record = json.load(open(os.path.join(run_a, "data.json")))
    summary = json.load(open(os.path.join(run_a, "summary.json")))
    assert record["expert_sha256"] == summary["expert_sha256"] and record["behaviour_sha256"] == summary["behaviour_sha256"]
    run_b = str(tmp_path / "copied")
    shutil.copytree(run_a, run_b, ignore=shutil.ignore_patterns("*.lock"))
    json.dump(dict(record, expert_sha256="0" * 64), open(os.path.join(run_b, "data.json"), "w"))
    before = {f: os.path.getmtime(os.path.join(d, f)) for d, _, fs in os.walk(run_b) for f in fs}
    p = subprocess.run(train_cmd(assets, run_b, "--resume"), env=cli_env(assets, tmp), capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr[-2000:]
    assert "was started on expert data 000000000000" in p.stderr and "--overwrite" in p.stderr
    after = {f: os.path.getmtime(os.path.join(d, f)) for d, _, fs in os.walk(run_b) for f in fs}
    assert {f: t for f, t in after.items() if not f.endswith(".lock")} == {f: t for f, t in before.items()
                                                                            if not f.endswith(".lock")}


@pytest.mark.parametrize("extra,needle", [
    (["--expert-trajs", "0"], "--expert-trajs must be >= 1"),
    (["--expert-trajs", "50"], "more than the 6 trajectories"),
    (["--horizon", "0"], "--horizon must be >= 1"),
    (["--rollouts", "-5"], "--rollouts must be >= 1"),
    (["--penalty-coef", "-1"], "--penalty-coef must be >= 0"),
    (["--penalty-coef", "nan"], "--penalty-coef must be >= 0 (a finite number), got nan"),
    (["--bc-coef", "inf"], "--bc-coef must be >= 0 (a finite number), got inf"),
    (["--disc-clip", "0"], "--disc-clip must be > 0"),
    (["--behaviour-size", "10"], "--behaviour-size must be >= 1000"),
    (["--model-logvar-min", "1"], "--model-logvar-min must be < 0.5"),
    (["--seeds", "-1"], "--seeds must be >= 0"),
])
def test_bad_arguments_exit_2_and_write_nothing(assets, tmp_path, extra, needle):
    run_dir = str(tmp_path / "run")
    p = subprocess.run(train_cmd(assets, run_dir, *extra), env=cli_env(assets, str(tmp_path)), capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, p.stderr[-2000:]
    assert needle in p.stderr and "Traceback" not in p.stderr
    assert not os.path.exists(run_dir)


@pytest.mark.parametrize("algo", ["bc", "advil", "alg1", "alg2_expert", "offline_rl"])
def test_every_algorithm_runs_end_to_end(assets, tmp_path, algo):
    run_dir = str(tmp_path / "run")
    small = ["--rollouts", "16", "--horizon", "3"] if algo == "advil" else []
    p = subprocess.run(train_cmd(assets, run_dir, "--algo", algo, "--epochs", "2", "--seeds", "0", *small),
                       env=cli_env(assets, str(tmp_path)), capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    s = json.load(open(os.path.join(run_dir, "summary.json")))
    assert s["algo"] == algo and len(s["scores"]) == 1 and np.isfinite(s["scores"][0])
    if algo == "advil":  # on the CPU, auto rolls out in C MuJoCo; other algorithms record no simulator
        assert s["true_env_sim"] == "mujoco"
    else:
        assert "true_env_sim" not in s
    if algo == "alg2_expert":
        assert s["behaviour"] == "none" and "falls back to 'expert'" in p.stdout
    if algo == "offline_rl":
        assert "reward model: train MSE" in p.stdout


def test_weighted_bc_runs_end_to_end_without_training_bc_unless_asked(assets, tmp_path):
    """--algo dwbc: its own result and policy; with --no-compare-bc no BC is trained at all
    (no bc.json, no "bc" result), with the default BC is trained and shown beside it."""
    flags = ("--no-compare-bc", "--compare-bc")
    dirs = [str(tmp_path / flag.strip("-")) for flag in flags]
    done = run_together([(train_cmd(assets, d, "--algo", "dwbc", "--seeds", "0", flag), cli_env(assets, d + "_tmp"))
                         for flag, d in zip(flags, dirs)])
    runs = {}
    for flag, run_dir, p in zip(flags, dirs, done):
        assert p.returncode == 0, p.stderr[-3000:]
        runs[flag] = (run_dir, json.load(open(os.path.join(run_dir, "summary.json"))), p.stdout)
    run_dir, s, out = runs["--no-compare-bc"]
    assert s["algo"] == "dwbc" and set(s["results"]) == {"dwbc"} and np.isfinite(s["scores"][0])
    assert not os.path.exists(os.path.join(run_dir, "bc.json"))
    assert not any(line.startswith("bc: normalised score") for line in out.splitlines())
    run_dir, s, out = runs["--compare-bc"]
    assert set(s["results"]) == {"bc", "dwbc"}
    assert any(line.startswith("bc: normalised score") for line in out.splitlines())


def test_load_policy_reproduces_the_evaluated_policy(uninterrupted):
    import jax
    import jax.numpy as jnp

    import mboil_jax
    from mboil_jax.run.load import policy_params

    run_dir, _, _ = uninterrupted
    obs = jnp.asarray(np.random.default_rng(0).normal(size=(5, 11)), jnp.float32)
    act0 = jax.jit(mboil_jax.load_policy(run_dir, seed_index=0))
    act1 = mboil_jax.load_policy(run_dir, seed_index=1)
    a0 = np.asarray(act0(obs, jax.random.PRNGKey(0)))
    assert a0.shape == (5, 3) and np.all(np.abs(a0) <= 1.0)
    assert not np.allclose(a0, np.asarray(act1(obs, None)))
    bc = mboil_jax.load_policy(run_dir, which="bc")
    assert np.asarray(bc(obs, None)).shape == (5, 3)
    assert np.asarray(policy_params(run_dir).log_std).shape == (2, 3)


def test_exported_policy_file_acts_like_the_run(uninterrupted, tmp_path):
    """experiments/export_policies.py writes the final and BC actors of a run as one .npz;
    mboil_jax.run.load.exported_policy acts exactly as load_policy on the run directory."""
    import jax.numpy as jnp

    import mboil_jax
    from mboil_jax.run.load import exported_policy

    run_dir, _, _ = uninterrupted
    here = os.path.dirname(os.path.abspath(__file__))
    p = subprocess.run([sys.executable, os.path.join(here, "..", "experiments", "export_policies.py"), str(tmp_path),
                        run_dir], capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, JAX_PLATFORMS="cpu"))
    assert p.returncode == 0, p.stderr[-2000:]
    path = os.path.join(tmp_path, os.path.basename(run_dir) + ".npz")
    obs = jnp.asarray(np.random.default_rng(1).normal(size=(7, 11)), jnp.float32)
    for i in (0, 1):
        for which, run_which in (("final", None), ("bc", "bc")):
            want = np.asarray(mboil_jax.load_policy(run_dir, seed_index=i, which=run_which)(obs, None))
            got = np.asarray(exported_policy(path, seed_index=i, which=which)(obs))
            np.testing.assert_allclose(got, want, atol=1e-6)
    with pytest.raises(IndexError):
        exported_policy(path, seed_index=2)
    # exported again: kept (the same run); a file of another run of the cell (its config differs) is replaced
    export = lambda: subprocess.run([sys.executable, os.path.join(here, "..", "experiments", "export_policies.py"),  # noqa: E731
                                     str(tmp_path), run_dir], capture_output=True, text=True, timeout=300,
                                    env=dict(os.environ, JAX_PLATFORMS="cpu"))
    before = os.path.getmtime(path)
    assert export().returncode == 0 and os.path.getmtime(path) == before
    np.savez(path, config_json=np.frombuffer(b'{"penalty_coef": 9.0}', np.uint8))
    p = export()
    assert p.returncode == 0 and "replacing" in p.stdout
    np.testing.assert_allclose(np.asarray(exported_policy(path, seed_index=0)(obs)),
                               np.asarray(mboil_jax.load_policy(run_dir, seed_index=0)(obs, None)), atol=1e-6)


def test_alg2_starts_from_the_bc_policy(uninterrupted):
    """--policy-init bc (default): after a few epochs each seed's actor is still near that
    seed's BC actor, much nearer than two independently initialised BC actors are."""
    import jax

    from mboil_jax.run.load import policy_params

    run_dir, _, _ = uninterrupted
    flat = lambda p, i: np.concatenate([np.ravel(np.asarray(x)[i]) for x in jax.tree_util.tree_leaves(p.actor)])  # noqa: E731
    alg2, bc = policy_params(run_dir), policy_params(run_dir, "bc")
    spread = np.linalg.norm(flat(bc, 0) - flat(bc, 1))
    for i in (0, 1):
        assert np.linalg.norm(flat(alg2, i) - flat(bc, i)) < 0.5 * spread


def test_diagnose_writes_json_and_png(assets, uninterrupted):
    run_dir, _, tmp = uninterrupted
    p = subprocess.run([sys.executable, "-m", "mboil_jax.diagnose", "--run-dir", run_dir, "--n", "16", "--horizon", "4",
                        "--check-horizon", "5", "--heldout-size", "2000", "--disc-episodes", "3"],
                       env=cli_env(assets, tmp), capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.load(open(os.path.join(run_dir, "diagnose.json")))
    assert len(out["one_step_error"]) == 4 and all(np.isfinite(out["open_loop_error"]))
    assert "disc_logit_expert" in out and os.path.getsize(os.path.join(run_dir, "diagnose.png")) > 1000
    # the discriminator report: held-out expert episodes and every policy with and without noise
    disc = json.load(open(os.path.join(run_dir, "discriminator.json")))
    assert set(disc["groups"]) == {"expert (held-out episodes)", "bc", "bc + noise 0.3", "alg2", "alg2 + noise 0.3",
                                   "random"}
    assert all(0.0 <= g["auc_expert_vs_group"] <= 1.0 and g["states"] > 0 for g in disc["groups"].values())
    assert disc["episodes"] == sum(g["episodes"] for g in disc["groups"].values())
    assert -1.0 <= disc["spearman_episode_reward_return"] <= 1.0 and disc["reference_episodes"] >= 1
    # the per-sample uncertainty report: every estimator, for BC, the run's policy and random actions
    rep = json.load(open(os.path.join(run_dir, "uncertainty.json")))
    from mboil_jax.method.dynamics import UNCERTAINTY

    assert set(rep["policies"]) == {"bc", "alg2", "random"} and rep["estimators"] == list(UNCERTAINTY)
    for pol in rep["policies"].values():
        assert pol["transitions"] > 0 and set(pol["u"]) == set(UNCERTAINTY)
        assert all(-1.0 <= u["spearman"] <= 1.0 and u["p10"] <= u["p50"] <= u["p90"] for u in pol["u"].values())
        assert len(pol["bounds"]["either_per_dim"]) == 11
    assert set(rep["sets"]) == {"behaviour_heldout", "behaviour_states_random_actions", "expert_heldout"}
    assert rep["heldout_behaviour_data"]["held_out"] is True  # the fake behaviour data is a generated w set
    assert set(rep["acceptance"]["checks"]) == {"spearman", "p90_p10", "random_above_behaviour", "no_dim_at_bound"}
    assert len(rep["samples"]["bc"]["u"]) == rep["policies"]["bc"]["transitions"]
    assert os.path.getsize(os.path.join(run_dir, "uncertainty.png")) > 1000
    # each report says what produced it
    for r in (out, disc, rep):
        assert r["provenance"]["command"].startswith("python -m mboil_jax.diagnose --run-dir ")
        assert r["provenance"]["device"].startswith("cpu:") and r["provenance"]["wall_s"] > 0 and r["provenance"]["commit"]
    # the record says whether U told the rollout states from the data's
    s = json.load(open(os.path.join(run_dir, "summary.json")))
    sig = s["results"]["alg2"]["penalty_signal"]
    assert len(sig["u_over_ref"]) == 2 and isinstance(sig["tracks_state"], bool) and sig["note"]


def test_seeds_sharded_over_4_host_devices_match_one_device(assets, tmp_path):
    runs, jobs = {}, []
    for n_dev in (1, 4):
        env = cli_env(assets, str(tmp_path / f"d{n_dev}"))
        env["XLA_FLAGS"] += f" --xla_force_host_platform_device_count={n_dev}"
        env["JAX_DEFAULT_MATMUL_PRECISION"] = "highest"
        runs[n_dev] = str(tmp_path / f"run{n_dev}")
        # the sharded part is the training loop: start it from the same place on both (the
        # unsharded BC warm start and shared model fit are left out of the comparison)
        jobs.append((train_cmd(assets, runs[n_dev], "--seeds", "0", "1", "2", "3", "--epochs", "2",
                               "--no-compare-bc", "--policy-init", "scratch", "--model-fit", "per_subset"), env))
    for n_dev, p in zip((1, 4), run_together(jobs)):
        assert p.returncode == 0, p.stderr[-3000:]
        assert ("sharded over 4 devices" in p.stdout) == (n_dev == 4)
    import jax

    from mboil_jax.run.load import policy_params

    def params(run_dir):
        return [np.asarray(x) for x in jax.tree_util.tree_leaves(policy_params(run_dir))]

    for x, y in zip(params(runs[1]), params(runs[4])):
        np.testing.assert_allclose(x, y, atol=1e-5, rtol=1e-5)


def test_evaluate_in_gymnasium_reports_both_scores(assets, uninterrupted):
    run_dir, _, tmp = uninterrupted
    p = subprocess.run([sys.executable, "-m", "mboil_jax.evaluate", "--run-dir", run_dir, "--gymnasium",
                        "--episodes", "2", "--max-steps", "50"], env=cli_env(assets, tmp), capture_output=True,
                       text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["gym_id"] == "Hopper-v5" and out["episodes"] == 2
    ref_lo, ref_hi = -20.272305, 3234.3
    assert abs(out["d4rl_normalised_score"] - (out["return_mean"] - ref_lo) / (ref_hi - ref_lo)) < 1e-9
    assert abs(out["normalised_score"] - (out["return_mean"] - 10.0) / 90.0) < 1e-9  # the fake manifest's refs


def test_penalty_coefficient_is_lambda_over_each_lanes_reference(assets, tmp_path):
    """--penalty-scale data: each lane's coefficient is lambda / U_ref of its own model;
    --penalty-scale none: lambda itself (the raw penalty)."""
    import dataclasses

    from mboil_jax.data import select_trajectories
    from mboil_jax.envs import get_task
    from mboil_jax.method.ppo import ActorCritic
    from mboil_jax.run import epoch_data, inputs
    from mboil_jax.run.config import TrainConfig

    cfg = TrainConfig(expert_data=assets["expert"], behaviour_data=assets["behaviour"], seeds=(0, 1), expert_trajs=1,
                      model_max_epochs=1, model_steps_per_epoch=5, model_finetune_epochs=1, rollouts=16,
                      data_dir=str(tmp_path), progress=False).resolved()
    expert, behaviour, _, _ = inputs.load_data(cfg)
    subsets = [select_trajectories(expert, 1, s) for s in cfg.seeds]
    ac = ActorCritic(expert.observations.shape[1], expert.actions.shape[1])
    _, data, fits = epoch_data.prepare_model_based(cfg, expert, behaviour, subsets, ac, get_task(cfg.env), lambda m: None)
    refs = [f["penalty_ref"] for f in fits]
    assert refs[0] != refs[1]  # one trajectory: a different expert subset, so a different model, per seed
    np.testing.assert_allclose(np.asarray(data.penalty_coef), [0.05 / r for r in refs], rtol=1e-6)
    raw = dataclasses.replace(cfg, penalty_scale="none", penalty_coef=None).resolved()
    _, data_raw, fits_raw = epoch_data.prepare_model_based(raw, expert, behaviour, subsets, ac, get_task(cfg.env),
                                                      lambda m: None)
    np.testing.assert_allclose(np.asarray(data_raw.penalty_coef), [1.0, 1.0])
    # U_ref is still measured (the record's penalty_signal compares U along the rollouts with it)
    assert all(f["penalty_ref"] > 0 and f["penalty_ref_p90_p10"] >= 1.0 for f in fits_raw)


FAILING_SAVE = """
import errno, os, sys
from mboil_jax import train
from mboil_jax.run import checkpoint, epoch_data, inputs, lane_models
real, calls = checkpoint.Checkpointer.save, []
def save(self, step, tree):  # the loop's second save fails part-way: data written, never finalised
    if os.path.basename(os.path.dirname(self.dir)) == "bc_training":  # BC's own checkpoints
        return real(self, step, tree)
    calls.append(step)
    if len(calls) != 2:
        return real(self, step, tree)
    keep = os.rename, os.replace
    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")
    os.rename = os.replace = full
    try:
        real(self, step, tree)
    finally:
        os.rename, os.replace = keep
checkpoint.Checkpointer.save = save
train.main(sys.argv[1:])
"""


def test_a_checkpoint_write_failing_part_way_keeps_the_last_one_and_resume_matches(assets, uninterrupted, tmp_path):
    import shutil

    run_a = uninterrupted[0]
    run_b = str(tmp_path / "run")
    env = cli_env(assets, str(tmp_path))
    p = subprocess.run([sys.executable, "-c", FAILING_SAVE, *train_cmd(assets, run_b)[3:]], env=env,
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 3, p.stderr[-3000:]
    last = p.stderr.strip().splitlines()[-1]  # (orbax logs its writer thread's traceback above it)
    assert last.startswith("error: run stopped: the checkpoint at epoch 4 could not be written"), last
    assert "No space left" in last and "epoch 2 is kept" in last and "--resume" in last
    assert "2" in os.listdir(os.path.join(run_b, "checkpoints")) and not os.path.exists(os.path.join(run_b, "summary.json"))
    # a run directory from before the fit records were kept: U_ref is measured again on its models
    fits_kept = json.load(open(os.path.join(run_b, "model_fits.json")))
    os.unlink(os.path.join(run_b, "model_fits.json"))
    p = subprocess.run(train_cmd(assets, run_b, "--resume"), env=env, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "resumed from" in p.stdout and "with the models this run trained with" in p.stdout
    again = json.load(open(os.path.join(run_b, "summary.json")))["results"]["alg2"]["model_fits"]
    np.testing.assert_allclose([f["penalty_ref"] for f in again], [f["penalty_ref"] for f in fits_kept], rtol=1e-6)
    assert all("measured again" in f["source"] for f in again)
    assert json.load(open(os.path.join(run_a, "summary.json")))["scores"] == json.load(
        open(os.path.join(run_b, "summary.json")))["scores"]
    for x, y in zip(_final_params(run_a), _final_params(run_b)):
        np.testing.assert_array_equal(x, y)
    # a damaged newest checkpoint: --resume falls back to the one before it, with a warning
    run_c = str(tmp_path / "damaged")
    shutil.copytree(run_b, run_c)
    os.unlink(os.path.join(run_c, "summary.json"))
    for root, _, files in os.walk(os.path.join(run_c, "checkpoints", "6")):
        for f in files:
            open(os.path.join(root, f), "wb").close()  # truncated to zero bytes
    p = subprocess.run(train_cmd(assets, run_c, "--resume"), env=env, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "the checkpoint at epoch 6 cannot be read" in p.stdout and "resumed from" in p.stdout
    assert os.listdir(os.path.join(run_c, "checkpoints_unreadable"))
    for x, y in zip(_final_params(run_a), _final_params(run_c)):
        np.testing.assert_array_equal(x, y)


def test_fine_tunes_as_lanes_give_the_models_of_one_by_one(assets, tmp_path):
    """--model-finetune-lanes fits the seeds' fine-tunes in one computation; the models (and so
    U_ref) equal the one-by-one fits up to float rounding; a second call loads them from the cache."""
    import dataclasses

    import jax

    from mboil_jax.data import select_trajectories
    from mboil_jax.envs import get_task
    from mboil_jax.method.dynamics import Dynamics
    from mboil_jax.run import inputs, lane_models
    from mboil_jax.run.config import TrainConfig

    cfg = TrainConfig(expert_data=assets["expert"], behaviour_data=assets["behaviour"], seeds=(0, 1, 2), expert_trajs=1,
                      model_max_epochs=1, model_steps_per_epoch=5, model_finetune_epochs=2, progress=False,
                      data_dir=str(tmp_path / "one")).resolved()
    expert, behaviour, _, _ = inputs.load_data(cfg)
    subsets = [select_trajectories(expert, 1, s) for s in cfg.seeds]
    dyn = Dynamics(expert.observations.shape[1], expert.actions.shape[1], lane_models.dynamics_config(cfg), task=get_task(cfg.env))
    one, fits_one = lane_models.fit_lane_models(cfg, dyn, behaviour, subsets, say=lambda m: None)
    lanes_cfg = dataclasses.replace(cfg, model_finetune_lanes=True, data_dir=str(tmp_path / "lanes"))
    said = []
    lanes, fits_lanes = lane_models.fit_lane_models(lanes_cfg, dyn, behaviour, subsets, say=said.append)
    assert [f["lanes"] for f in fits_lanes] == [3, 3, 3] and "lanes" not in fits_one[0]
    for a, b in zip(one, lanes):
        for x, y in zip(jax.tree_util.tree_leaves(a.params), jax.tree_util.tree_leaves(b.params)):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=2e-5)
    np.testing.assert_allclose([f["penalty_ref"] for f in fits_one], [f["penalty_ref"] for f in fits_lanes], rtol=1e-4)
    said.clear()
    lane_models.fit_lane_models(lanes_cfg, dyn, behaviour, subsets, say=said.append)
    assert sum(m.startswith("loaded cached dynamics model") for m in said) == 4  # the shared fit and 3 fine-tunes


def test_diagnose_names_the_refit_it_measured():
    """A diagnose report from a setting (``--env``) refits T_l; ``fit_summary`` keeps where and how
    long (its own and its shared fit's epochs, stop reason, holdout MSE, tag, machines), not the
    fit's history."""
    from mboil_jax.diagnose import fit_summary

    seg = [{"epochs": [0, 135], "device": "gpu:NVIDIA H200", "wall_s": 216.4}]
    info = {"epochs": 10, "stop": "max_epochs", "holdout_mse_elites": 0.003, "tag": "ft", "history": [1, 2],
            "fit_segments": [{"epochs": [0, 10], "device": "cpu:cpu", "wall_s": 300.0}],
            "shared_fit": {"epochs": 135, "stop": "early_stopping", "tag": "114accf3", "fit_segments": seg, "history": [3]}}
    out = fit_summary(info)
    assert out["shared_fit"] == {"epochs": 135, "stop": "early_stopping", "tag": "114accf3", "fit_segments": seg}
    assert "history" not in out and out["fit_segments"][0]["device"] == "cpu:cpu" and out["tag"] == "ft"
    assert "shared_fit" not in fit_summary({"epochs": 3, "stop": "early_stopping"})


def test_tune_sweep_runs_its_grid_as_lanes_of_the_trainers_data(assets, tmp_path):
    """experiments/tune_alg2.py: a 2-point lambda grid over 2 seeds runs as 4 lanes of the data the
    trainer prepares (every per-lane field tiled, e.g. the start-mode fields: a sweep once failed
    on them), records one run per (lambda, seed) with lambda / U_ref as its coefficient, and leaves
    no progress file behind once it finished; the lambda-0 lanes pay no penalty.
    Resumable: the same sweep stopped by --time-budget-s after its first chunk (exit 3, its
    progress kept, no record) and run again finishes with the uninterrupted sweep's record."""
    def sweep(out, *extra):
        cmd = [sys.executable, os.path.join(os.path.dirname(__file__), "..", "experiments", "tune_alg2.py"),
               "--expert-data", assets["expert"], "--behaviour-data", assets["behaviour"], "--data-dir", str(tmp_path),
               "--seeds", "0", "1", "--expert-trajs", "1", "--penalty-coefs", "0", "0.5", "--policy-stds", "0.3",
               "--epochs", "3", "--eval-every", "1", "--eval-episodes", "1", "--bc-steps", "10", "--rollouts", "32",
               "--model-max-epochs", "1", "--model-steps-per-epoch", "5", "--model-finetune-epochs", "1", "--out", out,
               *extra]
        return subprocess.run(cmd, env=cli_env(assets, str(tmp_path)), capture_output=True, text=True, timeout=900)

    out = str(tmp_path / "tune.json")
    p = sweep(out)
    assert p.returncode == 0, p.stderr[-3000:]
    rec = json.load(open(out))
    runs = [(r["penalty_coef"], r["seed"]) for r in rec["runs"]]
    assert runs == [(0.0, 0), (0.0, 1), (0.5, 0), (0.5, 1)]
    assert [len(r["curve"]) for r in rec["runs"]] == [3] * 4
    pen = {(r["penalty_coef"], r["seed"]): r["penalty_mean"][-1] for r in rec["runs"]}
    assert pen[(0.0, 0)] == 0.0 and pen[(0.0, 1)] == 0.0 and pen[(0.5, 0)] > 0 and pen[(0.5, 1)] > 0
    assert not [f for f in os.listdir(tmp_path) if ".partial" in f]

    cut = str(tmp_path / "cut.json")
    p = sweep(cut, "--time-budget-s", "0")
    assert p.returncode == 3 and "stopped at epoch 1 of 3" in p.stdout, (p.stdout[-2000:], p.stderr[-3000:])
    assert not os.path.exists(cut)
    partial = json.load(open(tmp_path / "cut.partial_std0.3.json"))
    assert partial["epochs_done"] == 1 and partial["complete"] is False
    p = sweep(cut)
    assert p.returncode == 0 and "resumed from" in p.stdout and "at epoch 1 of 3" in p.stdout, p.stderr[-3000:]
    resumed = json.load(open(cut))
    for a, b in zip(rec["runs"], resumed["runs"]):
        assert (a["penalty_coef"], a["seed"]) == (b["penalty_coef"], b["seed"])
        np.testing.assert_allclose(b["curve"], a["curve"], atol=1e-6)
        np.testing.assert_allclose(b["final_score"], a["final_score"], atol=1e-6)
        np.testing.assert_allclose(b["penalty_mean"], a["penalty_mean"], rtol=1e-5)
    assert [g["epochs"] for g in resumed["train_segments"]["0.3"]] == [[0, 1], [1, 3]]
    assert not [f for f in os.listdir(tmp_path) if ".partial" in f]


def test_tune_sweep_refuses_to_continue_another_sweeps_progress(tmp_path):
    """tune_alg2.read_progress: a checkpoint continues only the progress of the same sweep (its
    --out and --time-budget-s aside), from the newest checkpoint its curves reach."""
    from mboil_jax.errors import UserError
    from mboil_jax.run.config import TrainConfig

    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))
    import tune_alg2

    tc = tune_alg2.TuneConfig(penalty_coefs=(0.0, 0.5), epochs=30)
    cfg = TrainConfig(epochs=30, progress=False).resolved()
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"identity": tune_alg2.sweep_identity(tc, cfg), "epochs_done": 20}))
    later = dataclasses.replace(tc, out="elsewhere.json", time_budget_s=5.0)
    assert tune_alg2.read_progress(str(path), later, cfg, [30, 20])[1] == 20  # 30: ahead of the curves
    with pytest.raises(UserError, match="penalty_coefs"):
        tune_alg2.read_progress(str(path), dataclasses.replace(tc, penalty_coefs=(0.0, 0.2)), cfg, [20])
    with pytest.raises(UserError, match="checkpoints are at epochs"):
        tune_alg2.read_progress(str(path), tc, cfg, [30])
    with pytest.raises(UserError, match="no progress file"):
        tune_alg2.read_progress(str(tmp_path / "none.json"), tc, cfg, [20])


def test_diagnose_of_an_expert_only_model_fits_the_subset_alone(assets, tmp_path):
    """diagnose --env ... --behaviour none (Table 3's alg2_expert): T_l fitted on the expert subset
    alone (its fit record has no shared fit), reports from w start states and a held-out w set."""
    env = cli_env(assets, str(tmp_path))
    p = subprocess.run([sys.executable, "-m", "mboil_jax.diagnose", "--env", "hopper", "--behaviour", "none",
                        "--expert-trajs", "2", "--seed", "0", "--preset", "quick", "--model-max-epochs", "1",
                        "--n", "8", "--check-horizon", "3", "--heldout-size", "1000", "--out-dir", str(tmp_path / "d")],
                       env=env, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    rep = json.load(open(tmp_path / "d" / "uncertainty.json"))
    assert "shared_fit" not in rep["model_fit"] and rep["policies"]["bc"]["transitions"] > 0
    assert rep["heldout_behaviour_data"]["held_out"] and rep["heldout_behaviour_data"]["kind"] == "w"
