"""The unattended GPU scripts: they parse, and a bad CACHE_IN stops them before any work."""
import glob
import os
import shutil
import sys
import subprocess

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPTS = sorted(glob.glob(os.path.join(ROOT, "experiments", "*.sh")) + glob.glob(os.path.join(ROOT, "scripts", "*.sh")))


def test_there_are_gpu_scripts_to_check():
    assert any(os.path.basename(s) == "gpu_penalty_fix.sh" for s in SCRIPTS)


@pytest.mark.parametrize("script", SCRIPTS, ids=os.path.basename)
def test_script_parses(script):
    r = subprocess.run(["bash", "-n", script], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("script", ["gpu_penalty_fix.sh", "gpu_fit_protocol.sh", "gpu_peers.sh"])
def test_pipeline_refuses_a_cache_in_that_is_not_a_folder(script, tmp_path):
    work = tmp_path / "work"
    cache = tmp_path / "cache"
    env = dict(os.environ, CACHE_IN=str(tmp_path / "missing"), MBOIL_CACHE=str(cache))
    r = subprocess.run(["bash", os.path.join(ROOT, "experiments", script), str(work), "100"],
                       capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 2
    assert "CACHE_IN" in r.stderr and "not a folder" in r.stderr
    assert not work.exists() and not cache.exists()  # nothing written, nothing copied


@pytest.mark.parametrize("script", ["gpu_penalty_fix.sh"])
def test_pipeline_states_its_usage_without_arguments(script):
    r = subprocess.run(["bash", os.path.join(ROOT, "experiments", script)], capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and "usage" in r.stderr


def _git(repo, *args):
    subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True)


def test_pack_then_unpack_moves_cells_and_policies_and_sets_old_records_aside(tmp_path):
    work = tmp_path / "work"
    (work / "results" / "cells").mkdir(parents=True)
    (work / "results" / "policies").mkdir()
    (work / "logs").mkdir()
    (work / "results" / "cells" / "walker2d-alg2-w-e3-behaviour-h10.json").write_text('{"new": 1}')
    (work / "results" / "finetune_expert.json").write_text("[]")
    (work / "results" / "cells_ablation").mkdir()
    (work / "results" / "cells_ablation" / "walker2d-alg2-w-e3-behaviour-h10--det.json").write_text('{"abl": 1}')
    (work / "results" / "policies" / "walker2d-alg2-w-e3-behaviour-h10.npz").write_bytes(b"policy")
    (work / "logs" / "stages.txt").write_text("0 s: start\n12 s: done\n")
    # a group stopped before it finished (gpu_run_all.sh PARTIAL=1): its archive comes in parts
    import io
    import tarfile

    (work / "resume").mkdir()
    with tarfile.open(work / "resume" / "run_all.tgz", "w:gz") as tar:
        blob = os.urandom(50_000)
        info = tarfile.TarInfo("hopper-advil-w-batch-e1-behaviour-h10/checkpoints/50/default/w")
        info.size = len(blob)
        tar.addfile(info, io.BytesIO(blob))
    with tarfile.open(work / "resume" / "advil_rollouts.tgz", "w:gz") as tar:  # advil_arms' stopped runs
        info = tarfile.TarInfo("hopper_r5000/checkpoints/300/state")
        info.size = 5
        tar.addfile(info, io.BytesIO(b"state"))
    # a tune_alg2.py sweep stopped before it finished: its folder (models, checkpoints) and curves
    sweep = work / "results" / "tune_penalty_hopper_sample_paper.partial_std0.3"
    (sweep / "checkpoints" / "100").mkdir(parents=True)
    (sweep / "checkpoints" / "100" / "state").write_bytes(os.urandom(30_000))
    (work / "results" / "tune_penalty_hopper_sample_paper.partial_std0.3.json").write_text('{"epochs_done": 100}')
    dest = tmp_path / "dest"
    r = subprocess.run(["bash", os.path.join(ROOT, "experiments", "gpu_pack.sh"), str(work), str(dest), "30"],
                       capture_output=True, text=True, timeout=60, env={**os.environ, "PART_SIZE": "20k"})
    assert r.returncode == 0, r.stderr
    parts = ([f"resume_run_all.tgz.part0{i}" for i in range(3)] + [f"resume_tune.tgz.part0{i}" for i in range(2)]
             + ["resume_advil_rollouts.tgz.part00"])
    assert sorted(os.listdir(dest)) == sorted(["policies_walker2d.tar", *parts, "results.tgz"])  # no temporaries left
    with tarfile.open(dest / "results.tgz") as tar:  # the curves, not the checkpoints
        names = tar.getnames()
    assert "results/tune_penalty_hopper_sample_paper.partial_std0.3.json" in names
    assert not [n for n in names if "checkpoints" in n]
    other = tmp_path / "other"  # TUNE_PACK names the sweeps whose checkpoints travel
    r = subprocess.run(["bash", os.path.join(ROOT, "experiments", "gpu_pack.sh"), str(work), str(other), "30"],
                       capture_output=True, text=True, timeout=60, env={**os.environ, "TUNE_PACK": "tune_penalty_walker2d*"})
    assert r.returncode == 0 and not [f for f in os.listdir(other) if f.startswith("resume_tune")], os.listdir(other)
    # packed again only when a sweep's files changed
    again = lambda: subprocess.run(["bash", os.path.join(ROOT, "experiments", "gpu_pack.sh"), str(work), str(dest), "30"],  # noqa: E731
                                   capture_output=True, text=True, timeout=60, env={**os.environ, "PART_SIZE": "20k"})
    first = (dest / "resume_tune.tgz.part00").stat().st_mtime_ns
    assert again().returncode == 0 and (dest / "resume_tune.tgz.part00").stat().st_mtime_ns == first
    (sweep / "checkpoints" / "100" / "state").write_bytes(os.urandom(30_000))
    assert again().returncode == 0 and (dest / "resume_tune.tgz.part00").stat().st_mtime_ns != first
    # a sweep whose record has landed finished: its folder does not travel (nor crowd out the rest)
    done_work = tmp_path / "done_work"
    shutil.copytree(work, done_work)
    (done_work / "results" / "tune_penalty_hopper_sample_paper.json").write_text('{"grid": []}')
    finished = tmp_path / "finished"
    r = subprocess.run(["bash", os.path.join(ROOT, "experiments", "gpu_pack.sh"), str(done_work), str(finished), "30"],
                       capture_output=True, text=True, timeout=60, env={**os.environ, "PART_SIZE": "20k"})
    assert r.returncode == 0 and not [f for f in os.listdir(finished) if f.startswith("resume_tune")], os.listdir(finished)
    with tarfile.open(finished / "results.tgz") as tar:
        assert "results/tune_penalty_hopper_sample_paper.json" in tar.getnames()

    repo = tmp_path / "repo"
    (repo / "experiments" / "results" / "cells").mkdir(parents=True)
    (repo / "experiments" / "results" / "policies").mkdir()
    for s in os.listdir(os.path.join(ROOT, "experiments")):  # the scripts (run_all.py --rehome among them)
        if s.endswith((".sh", ".py")) or s == "paper_reference.json":
            (repo / "experiments" / s).write_text(open(os.path.join(ROOT, "experiments", s)).read())
    old = repo / "experiments" / "results" / "cells" / "walker2d-alg2-w-e3-behaviour-h10.json"
    old.write_text('{"old": 1}')
    old_diag = repo / "experiments" / "results" / "diagnose" / "walker2d-alg2-w-e3-behaviour-h10"
    old_diag.mkdir(parents=True)
    (old_diag / "uncertainty.json").write_text('{"of": "the old run"}')
    _git(repo, "init", "-q")
    _git(repo, "add", ".")
    _git(repo, "-c", "user.email=t@t", "-c", "user.name=t", "commit", "-qm", "old")
    unpack = ["bash", str(repo / "experiments" / "gpu_unpack.sh"), str(dest)]
    r = subprocess.run(unpack, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert old.read_text() == '{"new": 1}'
    aside = repo / "experiments" / "results" / "cells_collapsed_u" / old.name
    assert aside.read_text() == '{"old": 1}'
    assert not old_diag.exists()  # the old run's diagnose went with it
    assert (aside.parent / "diagnose" / old_diag.name / "uncertainty.json").read_text() == '{"of": "the old run"}'
    assert (repo / "experiments" / "results" / "policies" / "walker2d-alg2-w-e3-behaviour-h10.npz").read_bytes() == b"policy"
    assert (repo / "runs" / "unpacked" / "results" / "finetune_expert.json").exists()
    joined = repo / "runs" / "resume" / "run_all.tgz"
    assert joined.read_bytes() == (work / "resume" / "run_all.tgz").read_bytes() and "RESUME_IN=" in r.stdout
    with tarfile.open(repo / "runs" / "resume" / "tune.tgz") as tar:
        assert {"results/tune_penalty_hopper_sample_paper.partial_std0.3/checkpoints/100/state",
                "results/tune_penalty_hopper_sample_paper.partial_std0.3.json"} <= set(tar.getnames())
    assert "TUNE_RESUME_IN=runs/resume/tune.tgz" in r.stdout
    with tarfile.open(repo / "runs" / "resume" / "advil_rollouts.tgz") as tar:
        assert tar.getnames() == ["hopper_r5000/checkpoints/300/state"]
    assert "ADVIL_RESUME_IN=runs/resume/advil_rollouts.tgz" in r.stdout
    abl = repo / "experiments" / "results" / "cells_ablation" / "walker2d-alg2-w-e3-behaviour-h10--det.json"
    assert abl.read_text() == '{"abl": 1}'
    abl.write_text('{"abl": "kept"}')  # an ablation record already there is never overwritten
    r = subprocess.run(unpack, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and abl.read_text() == '{"abl": "kept"}' and "exists and differs" in r.stderr
    # a second collection of the same cell keeps the record set aside the first time
    (dest / "results.tgz").touch()
    r = subprocess.run(unpack, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and aside.read_text() == '{"old": 1}'


def test_unpack_moves_a_replaced_record_to_the_cell_whose_run_it_is(tmp_path):
    """Walker2d's tuned lambda became 0.2: its Table 1 record at lambda 0 is the horizon study's
    lambda-0 run, so when the new Table 1 record comes back the old one moves (git mv, with its
    policy) to that cell instead of to a folder of replaced records."""
    import json

    repo = tmp_path / "repo"
    res = repo / "experiments" / "results"
    (res / "cells").mkdir(parents=True)
    (res / "policies").mkdir()
    for s in os.listdir(os.path.join(ROOT, "experiments")):
        if s.endswith((".sh", ".py")) or s == "paper_reference.json":
            (repo / "experiments" / s).write_text(open(os.path.join(ROOT, "experiments", s)).read())
    (res / "penalty_selection.json").write_text(json.dumps({"lambda": {"walker2d/aleatoric/sample": {"choice": 0.2}}}))
    name, lam0 = "walker2d-alg2-w-e3-behaviour-h10", "walker2d-alg2-w-e3-behaviour-h10-penalty-aleatoric-penalty-coef-0.0"

    def record(coef):
        fits = [{"stop": "early_stopping", "penalty_ref": 0.05, "shared_fit": {"stop": "early_stopping"}}] * 2
        return {"env": "walker2d", "algo": "alg2", "behaviour": "w", "expert_trajs": 3, "seeds": [0, 1, 2],
                "start_states": "behaviour", "horizon": 10, "epochs": 2000, "rollouts": 5000, "penalty": "aleatoric",
                "penalty_coef": coef, "penalty_scale": "data", "model_terminate": True, "scores": [0.3, 0.3, 0.3],
                "expert_data": "/d/walker2d_expert-sampled_50.npz", "device": "gpu:H100", "wall_s": 1.0,
                "command": f"train.py --env walker2d --algo alg2 --preset paper --penalty-coef {coef:g}",
                "results": {"alg2": {"uncertainty_mean": [0.06, 0.07], "model_fits": fits}}}
    (res / "cells" / f"{name}.json").write_text(json.dumps(record(0.0)))
    (res / "policies" / f"{name}.npz").write_bytes(b"lambda 0")
    dest = _committed_with_collection(repo, tmp_path / "dest", {f"results/cells/{name}.json": json.dumps(record(0.2)).encode()})
    r = subprocess.run(["bash", str(repo / "experiments" / "gpu_unpack.sh"), str(dest)], capture_output=True,
                       text=True, timeout=120, cwd=repo)
    assert r.returncode == 0, r.stderr
    assert json.loads((res / "cells" / f"{name}.json").read_text())["penalty_coef"] == 0.2
    assert json.loads((res / "cells" / f"{lam0}.json").read_text())["penalty_coef"] == 0.0
    assert (res / "policies" / f"{lam0}.npz").read_bytes() == b"lambda 0"
    assert not glob.glob(str(res / "cells_*" / "*.json"))  # nothing set aside
    staged = subprocess.run(["git", "-C", str(repo), "status", "--porcelain"], capture_output=True, text=True).stdout
    assert f"R  experiments/results/cells/{name}.json -> experiments/results/cells/{lam0}.json" in staged


def test_unpack_names_a_missing_archive(tmp_path):
    r = subprocess.run(["bash", os.path.join(ROOT, "experiments", "gpu_unpack.sh"), str(tmp_path)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "results.tgz does not exist" in r.stderr


def test_fitted_models_of_whole_datasets_travel_to_the_next_machine(tmp_path):
    """A pipeline run with CACHE_OUT=1: gpu_pack.sh brings the cache's fits of whole datasets
    (experiments/cache_pack.py: a model whose data_sha256 is a cached dataset's) with their info
    files, not the fine-tunes, snapshots or locks; gpu_unpack.sh lays them out in runs/cache_in
    like the cache, for CACHE_IN on the next machine."""
    import json

    cache = tmp_path / "cache"
    models = cache / "datasets" / "models"
    models.mkdir(parents=True)
    (cache / "datasets" / "hopper_w_1000000_seed0_g2.npz.json").write_text(json.dumps({"sha256": "aaa"}))
    for tag, sha in (("shared", "aaa"), ("finetune", "bbb")):
        (models / f"model_{tag}").mkdir()
        (models / f"model_{tag}" / "w").write_bytes(os.urandom(1000))
        (models / f"model_{tag}.json").write_text(json.dumps({"data_sha256": sha, "epochs": 7, "stop": "early_stopping"}))
    (models / "model_half").mkdir()  # a save cut off before its info file
    (models / "model_shared.lock").write_text("")
    (models / "lanes_x.partial").mkdir()
    work = tmp_path / "work"
    (work / "results").mkdir(parents=True)
    (work / "logs").mkdir()
    (work / "logs" / "stages.txt").write_text("0 s: start\n9 s: done\n")
    (work / "cache_out").write_text(str(cache))
    dest = tmp_path / "dest"
    r = subprocess.run(["bash", os.path.join(ROOT, "experiments", "gpu_pack.sh"), str(work), str(dest), "30"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert sorted(os.listdir(dest)) == ["cache_models.tgz.part00", "results.tgz"]
    assert [json.loads(x)["tag"] for x in (work / "cache" / "packed.txt").read_text().splitlines()] == ["shared"]

    repo = tmp_path / "repo"
    (repo / "experiments" / "results" / "cells").mkdir(parents=True)
    (repo / "experiments" / "gpu_unpack.sh").write_text(open(os.path.join(ROOT, "experiments", "gpu_unpack.sh")).read())
    r = subprocess.run(["bash", str(repo / "experiments" / "gpu_unpack.sh"), str(dest)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    got = repo / "runs" / "cache_in" / "datasets" / "models"
    assert sorted(os.listdir(got)) == ["model_shared", "model_shared.json"] and "CACHE_IN=runs/cache_in" in r.stdout
    assert (got / "model_shared" / "w").read_bytes() == (models / "model_shared" / "w").read_bytes()


def test_cache_pack_runs_where_the_package_is_not_installed(tmp_path):
    """On a GPU host the package is a copied tree, not installed: gpu_pack.sh's cache_pack.py
    finds it beside itself (run here by a python3 that sees numpy but not the installed
    package: no site processing, so no editable-install path)."""
    import json

    import numpy

    cache = tmp_path / "cache"
    models = cache / "datasets" / "models"
    models.mkdir(parents=True)
    (cache / "datasets" / "hopper_w_g2.npz.json").write_text(json.dumps({"sha256": "aaa"}))
    (models / "model_shared").mkdir()
    (models / "model_shared" / "w").write_bytes(b"x" * 100)
    (models / "model_shared.json").write_text(json.dumps({"data_sha256": "aaa", "epochs": 7, "stop": "early_stopping"}))
    bare = tmp_path / "bin" / "python3"
    bare.parent.mkdir()
    bare.write_text(f"#!/bin/bash\nPYTHONPATH={os.path.dirname(os.path.dirname(numpy.__file__))} exec {sys.executable} -S \"$@\"\n")
    bare.chmod(0o755)
    env = dict(os.environ, PATH=f"{bare.parent}:{os.environ['PATH']}")
    env.pop("PYTHONPATH", None)
    probe = subprocess.run(["python3", "-c", "import mboil_jax"], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert probe.returncode != 0 and "mboil_jax" in probe.stderr  # the package is not importable there
    r = subprocess.run(["python3", os.path.join(ROOT, "experiments", "cache_pack.py"), str(cache), str(tmp_path / "m.tgz")],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=60)
    assert r.returncode == 0, r.stderr
    assert [json.loads(x)["tag"] for x in r.stdout.splitlines()] == ["shared"] and (tmp_path / "m.tgz").exists()


FAKE_PYTHON = r"""#!/bin/bash
# logs its arguments; writes what the real command would (the --out record, a run's summary.json)
echo "$@" >> "$ARGV_LOG"
[ "$1" = - ] && [ -n "${REAL_PYTHON:-}" ] && exec "$REAL_PYTHON" "$@"  # a script on stdin: run it
case "$1 $2" in
  "-c "*) echo 0.2; exit 0;;
esac
case "$*" in
  *tune_alg2.py*) record=$(echo "$@" | sed -n 's/.*--out \([^ ]*\).*/\1/p'); echo '{}' > "$record";;
  *mboil_jax.train*) d=$(echo "$@" | sed -n 's/.*--run-dir \([^ ]*\).*/\1/p'); mkdir -p "$d"; echo '{}' > "$d/summary.json";;
  *select_penalty.py*) echo "hopper=0.05";;
  *"run_all.py --run"*) sleep 2; echo '{"cell": 1}' > experiments/results/cells/hopper-alg2-w-e3-behaviour-h15.json
                        mkdir -p experiments/results/cells_stale; echo '{"hopper-alg2-w-e3-behaviour-h10": ["x"]}' > experiments/results/cells_stale/reasons.json;;
esac
exit 0
"""


@pytest.mark.parametrize("rows", ["fit demos advil", "demos", "lambda"])
def test_protocol_rows_runs_each_arm_once(rows, tmp_path):
    """gpu_protocol_rows.sh with a stub python3: every (row, task, arm) is one process, except that
    the demos row's sampled arm is the fit row's early arm (copied, not run again) when both rows
    run at the same length; alone, the demos row runs both of its arms."""
    fake = tmp_path / "bin" / "python3"
    fake.parent.mkdir()
    fake.write_text(FAKE_PYTHON)
    fake.chmod(0o755)
    argv_log = tmp_path / "argv.txt"
    repo = tmp_path / "repo"
    subprocess.run(["git", "clone", "-q", ROOT, str(repo)], check=True)
    work = tmp_path / "work"
    env = dict(os.environ, PATH=f"{fake.parent}:{os.environ['PATH']}", ARGV_LOG=str(argv_log), ROWS=rows)
    if rows == "lambda":  # an earlier run's progress of hopper's grid: a curves file and its folder of checkpoints
        earlier = repo / "earlier"
        (earlier / "tune_penalty_hopper_sample_paper.partial_std0.3" / "checkpoints" / "900").mkdir(parents=True)
        (earlier / "tune_penalty_hopper_sample_paper.partial_std0.3.json").write_text('{"epochs_done": 900}')
        (earlier / "unrelated.json").write_text("{}")
        env["TUNE_RESUME_IN"] = "earlier"
    r = subprocess.run(["bash", str(repo / "experiments" / "gpu_protocol_rows.sh"), str(work), "300"], cwd=repo,
                       capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    tunes = [c for c in argv_log.read_text().splitlines() if "tune_alg2.py" in c]
    if rows == "lambda":  # the penalty grid at the paper preset and the tables' length, one process a task
        assert len(tunes) == 2 and all("--penalty-coefs 0 0.05 0.2 0.5 " in c and "--preset paper --epochs 2000 " in c
                                       for c in tunes)
        # each arm stops itself STOP_S (120 s) before the processes' share of the budget ends
        budget = [int(c.split("--time-budget-s ")[1].split()[0]) for c in tunes]
        assert all(0 < b <= 300 - 60 - 120 for b in budget), budget
        assert sorted(p.name for p in (work / "results").glob("tune_penalty_*")) == [
            "tune_penalty_hopper_sample_paper.json", "tune_penalty_hopper_sample_paper.partial_std0.3",
            "tune_penalty_hopper_sample_paper.partial_std0.3.json", "tune_penalty_walker2d_sample_paper.json"]
        assert (work / "results" / "tune_penalty_hopper_sample_paper.partial_std0.3" / "checkpoints" / "900").is_dir()
        assert not (work / "results" / "unrelated.json").exists()
        assert "resume: 2 progress files and folders from earlier" in (work / "logs" / "stages.txt").read_text()
        return
    demos = sorted(p.name for p in (work / "results" / "alg2_demos").iterdir())
    assert demos == ["hopper_deterministic.json", "hopper_sampled.json", "walker2d_deterministic.json",
                     "walker2d_sampled.json"]
    if rows == "demos":
        assert len(tunes) == 4 and sum("--expert-demos sampled" in c for c in tunes) == 2
        return
    assert len(tunes) == 6 and not any("--expert-demos sampled" in c for c in tunes)
    assert sum("--model-max-epochs 30 --model-finetune-epochs 3" in c for c in tunes) == 2
    assert sorted(p.name for p in (work / "results" / "fit_score").iterdir()) == [
        "hopper_capped.json", "hopper_early.json", "walker2d_capped.json", "walker2d_early.json"]
    trains = [c for c in argv_log.read_text().splitlines() if "mboil_jax.train" in c and "--algo advil" in c]
    assert sorted(c.split("--rollouts ")[1].split()[0] + c.split("--env ")[1].split()[0] for c in trains) == [
        "1000hopper", "1000walker2d", "5000hopper", "5000walker2d"]
    assert "the fit row's early arm" in (work / "logs" / "stages.txt").read_text()


def test_two_pipelines_bringing_the_same_cache_at_once_both_go_on(tmp_path):
    """experiments/cache_in.sh (gpu_pipeline.sh's CACHE_IN copy): four copies of one carried cache
    started together into one host cache all exit 0 (two pipelines once both stopped on the other's
    'File exists'), every file lands whole, and a file the host already had is kept."""
    src = tmp_path / "cache_in" / "datasets" / "models"
    for m in range(30):
        (src / f"model_{m}" / "d").mkdir(parents=True)
        (src / f"model_{m}" / "d" / "blob").write_bytes(os.urandom(20000))
        (src / f"model_{m}.json").write_text(f'{{"m": {m}}}')
    dst = tmp_path / "cache"
    (dst / "datasets" / "models").mkdir(parents=True)
    (dst / "datasets" / "models" / "model_0.json").write_text("host's own")
    script = os.path.join(ROOT, "experiments", "cache_in.sh")
    procs = [subprocess.Popen(["bash", script, str(tmp_path / "cache_in"), str(dst)], stderr=subprocess.PIPE, text=True)
             for _ in range(4)]
    errs = [p.communicate(timeout=60)[1] for p in procs]
    assert [p.returncode for p in procs] == [0] * 4, errs
    assert (dst / "datasets" / "models" / "model_0.json").read_text() == "host's own"
    for m in range(1, 30):
        assert (dst / "datasets" / "models" / f"model_{m}.json").read_text() == f'{{"m": {m}}}'
        assert (dst / "datasets" / "models" / f"model_{m}" / "d" / "blob").read_bytes() == \
            (src / f"model_{m}" / "d" / "blob").read_bytes()
    assert not [p for p in dst.rglob("*") if ".cache_in." in p.name]
    bad = subprocess.run(["bash", script, str(tmp_path / "missing"), str(dst)], capture_output=True, text=True)
    assert bad.returncode == 2 and "not a folder" in bad.stderr


def test_lambda_row_then_runs_the_tasks_cells_with_the_new_choice(tmp_path):
    """gpu_protocol_rows.sh ROWS=lambda THEN_TABLES=horizon (stub python3): once the task's grid has
    finished, its choice is made (select_penalty.py on that grid's record), then the task's horizon
    cells run (gpu_run_all.sh -> run_all.py --run) with the rest of the budget, after the choice; their
    records and stale index land in OUT_DIR/results. Without THEN_TABLES no cell runs."""
    import json

    fake = tmp_path / "bin" / "python3"
    fake.parent.mkdir()
    fake.write_text(FAKE_PYTHON)
    fake.chmod(0o755)
    repo = tmp_path / "repo"
    subprocess.run(["git", "clone", "-q", ROOT, str(repo)], check=True)
    for then, work, beh in (("horizon", tmp_path / "work", "w"), ("", tmp_path / "plain", "w"),
                            ("table1", tmp_path / "on_n", "n")):
        argv_log = tmp_path / f"argv_{then or 'none'}.txt"
        env = dict(os.environ, PATH=f"{fake.parent}:{os.environ['PATH']}", ARGV_LOG=str(argv_log), ROWS="lambda",
                   ROWS_ENVS="hopper", THEN_TABLES=then, REAL_PYTHON=sys.executable, LAMBDA_BEHAVIOUR=beh)
        r = subprocess.run(["bash", str(repo / "experiments" / "gpu_protocol_rows.sh"), str(work), "400"], cwd=repo,
                           capture_output=True, text=True, env=env, timeout=180)
        assert r.returncode == 0, r.stderr
        calls = argv_log.read_text().splitlines()
        runs = [i for i, c in enumerate(calls) if "run_all.py --run" in c]
        if not then:
            assert not runs and not any("select_penalty.py" in c for c in calls)
            continue
        sel = [i for i, c in enumerate(calls) if "select_penalty.py lambda" in c]
        tune = [i for i, c in enumerate(calls) if "tune_alg2.py" in c]
        assert len(sel) == 1 and len(runs) == 1 and tune[0] < sel[0] < runs[0]
        if beh == "n":  # the grid on n data: its own record, and the n cells run with its choice
            assert "--behaviour n" in calls[tune[0]] and "tune_penalty_hopper_sample_paper_n.json" in calls[sel[0]]
            assert "--tables table1 --envs hopper" in calls[runs[0]] and "--behaviours n" in calls[runs[0]]
            assert any("mboil_jax.data make --env hopper --kind n" in c for c in calls)  # n's dataset built first
            assert not any("mboil_jax.data make --env hopper --kind w" in c for c in calls)  # and no w data
            continue
        assert "--behaviour w" in calls[tune[0]]
        assert "tune_penalty_hopper_sample_paper.json" in calls[sel[0]]
        assert "--tables horizon --envs hopper" in calls[runs[0]] and "--behaviours w" in calls[runs[0]]
        stages = (work / "logs" / "stages.txt").read_text()
        assert "then hopper: lambda at the paper preset: hopper=0.05" in stages and "then hopper: cells exit 0" in stages
        assert json.loads((work / "results" / "cells" / "hopper-alg2-w-e3-behaviour-h15.json").read_text()) == {"cell": 1}
        assert "hopper-alg2-w-e3-behaviour-h10" in json.loads((work / "results" / "cells_stale" / "reasons.json").read_text())
        assert stages.rstrip().endswith("1 cell records: done")


ADVIL_STUB = r"""#!/bin/bash
# logs its arguments; a train run leaves a checkpoint, finishing (summary.json) only at 1000 rollouts
echo "$@" >> "$ARGV_LOG"
case "$*" in
  *resume_pack.py*|*summarise_runs.py*) exec "$REAL_PYTHON" "$@";;
  *mboil_jax.train*) d=$(echo "$@" | sed -n 's/.*--run-dir \([^ ]*\).*/\1/p'); mkdir -p "$d/checkpoints/7"
                     echo '{}' > "$d/config.json"; case "$*" in *"--rollouts 1000"*) echo '{}' > "$d/summary.json";; esac;;
esac
exit 0
"""


def test_advil_rollouts_packs_the_stopped_runs_and_a_later_run_resumes_them(tmp_path):
    """gpu_advil_rollouts.sh (gpu_pipeline.sh's advil_arms): the run that did not finish at its
    budget goes, newest checkpoint only, to OUT_DIR/resume/advil_rollouts.tgz; a later pipeline
    given it as ADVIL_RESUME_IN unpacks it where the same run continues (--resume)."""
    import tarfile

    fake = tmp_path / "bin" / "python3"
    fake.parent.mkdir()
    fake.write_text(ADVIL_STUB)
    fake.chmod(0o755)
    repo = tmp_path / "repo"
    (repo / "experiments").mkdir(parents=True)
    for s in os.listdir(os.path.join(ROOT, "experiments")):
        if s.endswith((".sh", ".py")):
            (repo / "experiments" / s).write_text(open(os.path.join(ROOT, "experiments", s)).read())
    argv_log = tmp_path / "argv.txt"
    env = dict(os.environ, PATH=f"{fake.parent}:{os.environ['PATH']}", ARGV_LOG=str(argv_log), ROLL_ENVS="hopper",
               REAL_PYTHON=sys.executable)
    script = str(repo / "experiments" / "gpu_advil_rollouts.sh")
    r = subprocess.run(["bash", script, str(tmp_path / "w1"), "300"], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    archive = tmp_path / "w1" / "resume" / "advil_rollouts.tgz"
    with tarfile.open(archive) as tar:
        names = tar.getnames()
    assert "hopper_r5000/checkpoints/7" in names and not [n for n in names if n.startswith("hopper_r1000")]
    assert "1 runs finished: done" in (tmp_path / "w1" / "logs" / "stages.txt").read_text()
    (repo / "runs" / "resume").mkdir(parents=True)
    (repo / "runs" / "resume" / "advil_rollouts.tgz").write_bytes(archive.read_bytes())
    argv_log.write_text("")
    r = subprocess.run(["bash", script, str(tmp_path / "w2"), "300"], capture_output=True, text=True, cwd=repo,
                       env={**env, "ADVIL_RESUME_IN": "runs/resume/advil_rollouts.tgz"}, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "advil: resumed hopper_r5000 from runs/resume/advil_rollouts.tgz" in (tmp_path / "w2" / "logs" / "stages.txt").read_text()
    assert (tmp_path / "w2" / "repo" / "runs" / "advil_rollouts" / "hopper_r5000" / "checkpoints" / "7").is_dir()
    trains = [c for c in argv_log.read_text().splitlines() if "mboil_jax.train" in c]
    assert len(trains) == 2 and all("--resume" in c for c in trains)


def test_unpack_sets_the_replaced_record_aside_over_an_older_one_with_its_own_diagnose(tmp_path):
    """A stale record replaced by a run goes to cells_stale/ even where a record set aside before
    has that name (the older one stays in git), so the folder's record and its diagnose report are
    of the same run: the diagnose of the run just replaced, not of the one before it."""
    import json

    repo = tmp_path / "repo"
    res = repo / "experiments" / "results"
    name = "hopper-alg2-w-e3-expert-h10"
    for d in ("cells", "cells_stale/diagnose/" + name, "diagnose/" + name):
        (res / d).mkdir(parents=True)
    for s in os.listdir(os.path.join(ROOT, "experiments")):
        if s.endswith((".sh", ".py")) or s == "paper_reference.json":
            (repo / "experiments" / s).write_text(open(os.path.join(ROOT, "experiments", s)).read())
    (res / "cells" / f"{name}.json").write_text('{"run": "second"}')
    (res / "diagnose" / name / "uncertainty.json").write_text('{"of": "second"}')
    (res / "cells_stale" / f"{name}.json").write_text('{"run": "first"}')
    (res / "cells_stale" / "diagnose" / name / "uncertainty.json").write_text('{"of": "first"}')
    (res / "cells_stale" / "reasons.json").write_text(json.dumps({name: ["old reason"]}))
    dest = _committed_with_collection(repo, tmp_path / "dest", {f"results/cells/{name}.json": b'{"run": "third"}',
                                                                "results/cells_stale/reasons.json":
                                                                json.dumps({name: ["lambda"]}).encode()})
    r = subprocess.run(["bash", str(repo / "experiments" / "gpu_unpack.sh"), str(dest)], capture_output=True,
                       text=True, timeout=120, cwd=repo)
    assert r.returncode == 0, r.stderr
    assert json.loads((res / "cells" / f"{name}.json").read_text()) == {"run": "third"}
    assert json.loads((res / "cells_stale" / f"{name}.json").read_text()) == {"run": "second"}
    assert json.loads((res / "cells_stale" / "diagnose" / name / "uncertainty.json").read_text()) == {"of": "second"}
    assert json.loads((res / "cells_stale" / "reasons.json").read_text())[name] == ["lambda"]
    assert not (res / "diagnose" / name).exists()


def _committed_with_collection(repo, dest, members: dict):
    """Commits ``repo`` as it is and writes ``dest/results.tgz`` (gpu_pack.sh's layout) holding
    ``members`` ({path in the archive: bytes}); returns ``dest``."""
    import io
    import tarfile

    _git(repo, "init", "-q")
    _git(repo, "add", ".")
    _git(repo, "-c", "user.email=t@t", "-c", "user.name=t", "commit", "-qm", "before the collection")
    dest.mkdir()
    with tarfile.open(dest / "results.tgz", "w:gz") as tar:
        for path, blob in members.items():
            info = tarfile.TarInfo(path)
            info.size = len(blob)
            tar.addfile(info, io.BytesIO(blob))
    return dest
