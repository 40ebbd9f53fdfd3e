"""The experiment runner: which commands it launches for which cells (no training)."""

import json
import os
import sys
import types

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments"))
import common  # noqa: E402


@pytest.fixture
def launched(monkeypatch, tmp_path):
    calls = []
    monkeypatch.setattr(common, "CELLS", str(tmp_path / "cells"))
    monkeypatch.setattr(common, "run_process", lambda cmd, deadline=None: calls.append(cmd) or 1)
    return calls


def args(tmp_path, **kw):
    return types.SimpleNamespace(plan_only=False, runs_root=str(tmp_path / "runs"), preset="paper", train_args="", **kw)


def test_cells_differing_only_in_expert_trajs_run_as_one_batch(launched, tmp_path):
    a = args(tmp_path)
    a.train_args = "--model-max-epochs 30"
    cells = [common.Cell("walker2d", "alg2", "w", n, (0, 1, 2)) for n in (1, 3, 10)]
    cells += [common.Cell("walker2d", "bc", "w", n, tuple(range(20))) for n in (1, 3)]
    cells += [common.Cell("walker2d", "alg2", "w", 3, (0, 1, 2), horizon=5)]
    common.execute(cells, a)
    mods = [c[c.index("-m") + 1] for c in launched]
    assert mods == ["mboil_jax.batch", "mboil_jax.batch", "mboil_jax.train"]
    first = launched[0]
    i = first.index("--expert-trajs")
    assert first[i + 1:i + 4] == ["1", "3", "10"] and first[i + 4].startswith("--")
    i = first.index("--run-dirs")
    assert first[i + 1:i + 4] == [os.path.join(a.runs_root, c.name) for c in cells[:3]]
    assert first[first.index("--batch-dir") + 1] == os.path.join(a.runs_root, "walker2d-alg2-w-batch-e1-e3-e10-behaviour-h10")
    assert "--model-max-epochs" in first and "--resume" not in first
    assert launched[1][launched[1].index("--seeds") + 1:launched[1].index("--seeds") + 21] == [str(s) for s in range(20)]
    assert launched[2][launched[2].index("--horizon") + 1] == "5" and "--run-dir" in launched[2]


def test_started_batch_resumes_and_finished_cells_are_skipped(launched, tmp_path):
    a = args(tmp_path)
    cells = [common.Cell("hopper", "alg2", "w", n, (0,)) for n in (1, 3, 10)]
    os.makedirs(os.path.join(a.runs_root, cells[1].name))
    open(os.path.join(a.runs_root, cells[1].name, "config.json"), "w").write("{}")
    os.makedirs(common.CELLS)
    open(os.path.join(common.CELLS, cells[0].name + ".json"), "w").write('{"scores": [0.5]}')
    common.execute(cells, a)
    assert len(launched) == 1 and "--resume" in launched[0]
    i = launched[0].index("--expert-trajs")
    assert launched[0][i + 1:i + 3] == ["3", "10"]
    r, ok = common.cell_result(cells[0], a, True)
    assert ok and r["scores"] == [0.5]
    r, ok = common.cell_result(cells[2], a, True)
    assert not ok and r["not_run"] == "failed"


def test_plan_only_launches_nothing(launched, tmp_path):
    a = args(tmp_path)
    a.plan_only = True
    common.execute([common.Cell("hopper", "bc", "w", 1, (0,))], a)
    assert launched == []


def test_rows_mark_cells_run_with_the_raw_penalty():
    """A model-based record without penalty_scale predates the flag (the raw penalty was
    the only one): its row says 'none' and its table cell carries the mark; current
    records and bc rows carry none."""
    old = {"algo": "alg2", "mean": 0.62, "std": 0.24, "penalty": "aleatoric", "penalty_coef": 1.0}
    new = dict(old, penalty_scale="data", penalty_coef=0.05)
    bc = {"algo": "bc", "mean": 0.09, "std": 0.04}
    assert common.row(old)["penalty_scale"] == "none" and common.row(new)["penalty_scale"] == "data"
    assert common.row(bc)["penalty_scale"] is None
    assert common.ours_vs_paper(common.row(old), [0.83, 0.11]) == "0.62 ± 0.24† | 0.83 ± 0.11"
    assert common.ours_vs_paper(common.row(new), [0.83, 0.11]) == "0.62 ± 0.24 | 0.83 ± 0.11"
    assert common.ours_vs_paper(common.row(bc), [0.15, 0.16]) == "0.09 ± 0.04 | 0.15 ± 0.16"


def test_rows_mark_cells_run_with_fewer_rollouts():
    """The rollout count comes from the record, or from an older record's command (its
    ``--rollouts`` flag, else the default): fewer than the default marks the cell; bc rows,
    which roll nothing out, are never marked."""
    base = {"algo": "advil", "mean": 0.74, "std": 0.16, "command": "train.py --env hopper --algo advil"}
    few_cmd = dict(base, command=base["command"] + " --rollouts 1000 --eval-episodes 5")
    few_key = dict(base, rollouts=1000)
    assert common.row(base)["rollouts"] == common.DEFAULT_ROLLOUTS == 5000
    assert common.row(few_cmd)["rollouts"] == common.row(few_key)["rollouts"] == 1000
    assert common.ours_vs_paper(common.row(few_cmd), [0.95, 0.03]) == "0.74 ± 0.16‡ | 0.95 ± 0.03"
    assert common.ours_vs_paper(common.row(base), [0.95, 0.03]) == "0.74 ± 0.16 | 0.95 ± 0.03"
    bc = {"algo": "bc", "mean": 0.27, "std": 0.10, "command": "train.py --algo bc --rollouts 1000"}
    assert common.ours_vs_paper(common.row(bc), [0.14, 0.18]) == "0.27 ± 0.10 | 0.14 ± 0.18"


def test_rows_mark_cells_trained_shorter_than_the_paper_preset():
    """A policy-training record with fewer epochs than the paper preset's is marked; one at
    the preset's length, a record without the field, and BC rows are not."""
    base = {"algo": "alg2", "mean": 0.46, "std": 0.09, "penalty_scale": "data", "command": "train.py --env walker2d"}
    n = common.PAPER_EPOCHS
    assert common.ours_vs_paper(common.row(dict(base, epochs=n // 2)), [0.73, 0.1]) == "0.46 ± 0.09§ | 0.73 ± 0.10"
    for r in (dict(base, epochs=n), base, dict(base, algo="bc", epochs=n // 2)):
        assert "§" not in common.ours_vs_paper(common.row(r), [0.73, 0.1])


def test_rows_mark_cells_trained_on_deterministic_demonstrations():
    """A record whose expert file is a deterministic one (kind ``expert_det``, or the old
    ``<env>_expert_<n>_`` name) is marked and differs in kind from a sampled one; a sampled
    record and one naming no file are not marked."""
    base = {"algo": "bc", "mean": 0.05, "std": 0.02, "command": "train.py --env hopper"}
    det = dict(base, expert_data="/d/hopper_expert_det_50_seed0_cf0cfc8434.npz")
    old = dict(base, expert_data="/d/hopper_expert_50_seed0_cf0cfc8434.npz")
    sampled = dict(base, expert_data="/d/hopper_expert-sampled_50_seed0_cf0cfc8434.npz")
    for r in (det, old):
        assert common.ours_vs_paper(common.row(r), [0.15, 0.16]) == "0.05 ± 0.02¶ | 0.15 ± 0.16"
        assert common.demos_differ(common.row(r), common.row(sampled))
    for r in (sampled, base):
        assert "¶" not in common.ours_vs_paper(common.row(r), [0.15, 0.16])
    assert not common.demos_differ(common.row(det), common.row(old))
    assert not common.demos_differ(common.row(det), common.row(dict(sampled, mean=None)))


def test_results_markdown_lists_each_runs_dataset_checksums(monkeypatch, tmp_path):
    """Each run line of a results file names the checksums of the data the cell trained on."""
    monkeypatch.setattr(common, "RESULTS", str(tmp_path))
    rec = {"env": "hopper", "algo": "alg2", "expert_trajs": 3, "start_states": "behaviour", "horizon": 10,
           "seeds": [0, 1, 2], "device": "cpu", "commit": "abc", "wall_s": 1.0, "mean": 0.5, "std": 0.1,
           "command": "train.py --env hopper", "behaviour_sha256": "375f5392" + "0" * 56, "expert_sha256": "903477cb" + "1" * 56}
    common.write_results("t", [common.row(rec), common.row(dict(rec, algo="bc", behaviour_sha256=None))], "", False)
    lines = [ln for ln in open(tmp_path / "t.md").read().splitlines() if ln.startswith("* hopper")]
    assert "behaviour data 375f5392, expert data 903477cb" in lines[0]
    assert "behaviour data" not in lines[1] and "expert data 903477cb" in lines[1]


def test_bc_demos_records_each_kind_with_its_references(tmp_path):
    """experiments/bc_demos.py: a row per (task, count, demonstration kind), scores under the
    manifest's, the dataset's own and D4RL's references, and the demonstrations' action noise."""
    import json
    import os
    import subprocess
    import sys

    here = os.path.dirname(os.path.abspath(__file__))
    env = dict(os.environ, MBOIL_CACHE=str(tmp_path / "cache"))
    p = subprocess.run([sys.executable, os.path.join(here, "..", "experiments", "bc_demos.py"), "--envs", "hopper",
                        "--trajs", "1", "--seeds", "2", "--bc-steps", "20", "--episodes", "1",
                        "--out-dir", str(tmp_path)], capture_output=True, text=True, timeout=900, env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    rows = json.load(open(tmp_path / "bc_demos.json"))
    assert sorted(r["demos"] for r in rows) == ["deterministic", "sampled"]
    for r in rows:
        assert set(r["scores"]) == {"manifest", "dataset_expert", "d4rl"} and len(r["returns"]) == 2
        dev = r["action_noise"]["executed_minus_deterministic_std"]
        assert (max(dev) < 1e-6) == (r["demos"] == "deterministic")
        assert r["references"]["dataset_expert"] > r["references"]["random"]
    assert "| hopper | 1 | sampled |" in (tmp_path / "bc_demos.md").read_text()


def test_training_length_finds_the_rising_cell(tmp_path):
    """training_length.py on synthetic cell records: per-seed slopes over the last five
    evaluations recovered exactly (score per 1000 epochs), the rising cell named, the flat task
    called flat; a 2000-epoch record with its whole curve that is flat at its end but rose after
    epoch 1000 makes its task not flat at 1000 (the gain from 1000 recovered exactly), and a
    record in the replaced folder is read and labelled as such."""
    import json

    import numpy as np
    import training_length

    rng = np.random.default_rng(0)
    current, replaced = tmp_path / "cells", tmp_path / "stale"
    current.mkdir(), replaced.mkdir()

    def write(folder, name, score_at, epochs=(600, 700, 800, 900, 1000), seeds=5):
        offsets = rng.normal(0, 0.05, seeds)
        evals = [{"epoch": e, "returns": [0.0] * seeds, "scores": [float(score_at(e) + o) for o in offsets]}
                 for e in epochs]
        rec = {"algo": "alg2", "epochs": int(epochs[-1]), "command": "x --eval-episodes 5", "device": "cpu",
               "commit": "c", "results": {"alg2": {"evals": evals, "scores": [0.5] * seeds}}}
        (folder / name).write_text(json.dumps(rec))

    write(current, "hopper-alg2-w-e3-behaviour-h10.json", lambda e: 0.3 + 4e-4 * e)
    write(current, "walker2d-alg2-w-e3-behaviour-h10.json", lambda e: 0.3)
    write(replaced, "walker2d-alg2-w-e1-behaviour-h10.json", lambda e: 0.2)
    # whole curve every 50 epochs to 2000: rises 2e-4 per epoch until 1800, flat after
    write(current, "halfcheetah-alg2-w-e3-behaviour-h10.json", lambda e: 0.3 + 2e-4 * min(e, 1800),
          epochs=tuple(range(50, 2001, 50)))
    (current / "hopper-bc-w-e3-behaviour-h10.json").write_text(json.dumps({"algo": "bc", "results": {"bc": {}}}))
    out = tmp_path / "tl"
    training_length.main(["--cells", str(current), str(replaced), "--out", str(out)])
    res = json.loads((tmp_path / "tl.json").read_text())
    by = {(c["env"], c["expert_trajs"]): c for c in res["cells"]}
    assert set(by) == {("hopper", 3), ("walker2d", 3), ("walker2d", 1), ("halfcheetah", 3)}  # BC has no evaluations
    assert abs(by["hopper", 3]["slope"][0] - 0.4) < 1e-6 and abs(by["walker2d", 3]["slope"][0]) < 1e-6
    assert by["walker2d", 1]["source"] == "replaced" and by["walker2d", 3]["source"] == "current"
    hc = by["halfcheetah", 3]
    assert hc["window"] == [1800, 2000] and abs(hc["slope"][0]) < 1e-6
    # last two (1950, 2000) minus the two ending at 1000 (950, 1000): 2e-4 * (1800 - 975)
    assert abs(hc["gain_from_1000"][0] - 2e-4 * 825) < 1e-6 and hc["gain_from_1000"][1] > 0
    assert res["verdict"]["hopper"]["flat_at_1000"] is False and res["verdict"]["hopper"]["rising_cells"] == ["alg2 w e3"]
    assert res["verdict"]["halfcheetah"]["flat_at_1000"] is False
    assert res["verdict"]["halfcheetah"]["rising_cells"] == ["alg2 w e3 (gain from 1000)"]
    assert res["verdict"]["halfcheetah"]["rising_at_2000"] == []
    assert res["verdict"]["walker2d"]["flat_at_1000"] is True
    assert "no: the tables need 2000 epochs" in (tmp_path / "tl.md").read_text()


def test_run_process_interrupts_at_the_deadline():
    """A process still running at the deadline gets SIGINT (the trainer's "stop after this
    chunk"), and its handler's exit status comes back."""
    import time

    prog = ("import signal, sys, time\n"
            "signal.signal(signal.SIGINT, lambda *a: sys.exit(7))\n"
            "time.sleep(60)\n")
    t = time.time()
    assert common.run_process([sys.executable, "-c", prog], deadline=time.time() + 3) == 7
    assert time.time() - t < 30
    assert common.run_process([sys.executable, "-c", "raise SystemExit(3)"]) == 3


def _record(algo="alg2", epochs=2000, rollouts=5000, expert="hopper_expert-sampled_50_seed0_x.npz", stop="early_stopping",
            u=(0.06, 0.07), ref=0.054, **kw):
    fits = [{"stop": stop, "penalty_ref": ref, "shared_fit": {"stop": "early_stopping"}} for _ in u]
    return {"env": "hopper", "algo": algo, "behaviour": "w", "expert_trajs": 3, "start_states": "behaviour",
            "epochs": epochs, "rollouts": rollouts, "penalty_scale": "data", "expert_data": "/d/" + expert,
            "device": "gpu:NVIDIA H100", "wall_s": 400.0, "batch": {"cells": ["a", "b"]},
            "results": {algo: {"uncertainty_mean": list(u), "model_fits": fits, "train_loop_wall_s": 300.0}}, **kw}


def test_run_all_finds_each_stale_reason_and_only_those():
    import run_all

    assert run_all.stale_reasons(_record()) == []
    assert run_all.stale_reasons(_record(epochs=1000)) == ["fewer epochs than the paper preset"]
    assert run_all.stale_reasons(_record(rollouts=1000)) == ["fewer rollouts than the default"]
    # recorded before summaries named the count: the command's flag says it
    assert run_all.stale_reasons(_record(rollouts=None, command="batch.py --env hopper --rollouts 1000")) == [
        "fewer rollouts than the default"]
    assert run_all.stale_reasons(_record(penalty_scale="none")) == ["raw penalty"]
    assert run_all.stale_reasons(_record(expert="hopper_expert_det_50_seed0_x.npz")) == ["deterministic demonstrations"]
    assert run_all.stale_reasons(_record(expert="hopper_expert_50_seed0_x.npz")) == ["deterministic demonstrations"]
    assert run_all.stale_reasons(_record(stop="max_epochs")) == ["model fit capped (no early stopping)"]
    # a fine-tune that ran the paper preset's whole 10 epochs followed its rule; 3 of them, or a
    # shared fit stopped at 30 of the preset's 200, did not
    rec = _record(stop="max_epochs")
    for f in rec["results"]["alg2"]["model_fits"]:
        f["epochs"], f["shared_fit"]["epochs"] = 10, 108
    assert run_all.stale_reasons(rec) == []
    rec["results"]["alg2"]["model_fits"][1]["epochs"] = 3
    assert run_all.stale_reasons(rec) == ["model fit capped (no early stopping)"]
    rec["results"]["alg2"]["model_fits"][1]["epochs"] = 10
    rec["results"]["alg2"]["model_fits"][0]["shared_fit"].update(epochs=30, stop="max_epochs")
    assert run_all.stale_reasons(rec) == ["model fit capped (no early stopping)"]
    # U equal to U_ref to 1% in every lane: constant; one lane off by more: not
    assert run_all.stale_reasons(_record(u=(2.0320, 2.0321), ref=2.03204)) == ["constant uncertainty penalty"]
    assert run_all.stale_reasons(_record(u=(2.0320, 2.2), ref=2.03204)) == []
    # BC trains no policy beyond BC: epochs, rollouts and penalty do not apply
    assert run_all.stale_reasons(_record(algo="bc", epochs=1000, rollouts=1000, penalty_scale="none")) == []


def test_penalised_cells_take_their_task_s_tuned_lambda_and_records_under_another_are_stale(tmp_path, monkeypatch):
    import json

    import run_all

    monkeypatch.setattr(common, "RESULTS", str(tmp_path))
    sel = {"lambda": {"hopper/aleatoric/sample/quick": {"choice": 0.0},
                      "walker2d/aleatoric/sample/quick": {"choice": 0.0},
                      "walker2d/aleatoric/sample/quick/no-terminate": {"choice": 0.5},
                      "halfcheetah/aleatoric/sample/quick": {"choice": 0.2}},
           "termination": {"hopper/aleatoric/sample/quick": {"choice": "terminate"},
                           "walker2d/aleatoric/sample/quick": {"choice": "no-terminate"}}}
    (tmp_path / common.PENALTY_SELECTION).write_text(json.dumps(sel))
    cell = lambda env, algo="alg2", extra=(): common.Cell(env, algo, "w", 3, (0, 1, 2), extra=extra)  # noqa: E731
    assert common.penalty_args(cell("hopper")) == ["--penalty-coef", "0"]
    assert common.penalty_args(cell("halfcheetah")) == ["--penalty-coef", "0.2"]
    # the termination choice picks the tuning whose lambda applies, and turns termination off
    assert common.penalty_args(cell("walker2d")) == ["--penalty-coef", "0.5", "--no-model-terminate"]
    # a cell or a command that sets lambda keeps it; BC carries no penalty; an untuned task: none
    assert common.penalty_args(cell("hopper", extra=("--penalty-coef", "0.05"))) == []
    assert common.penalty_args(cell("hopper"), ["--penalty-coef", "1.0"]) == []
    assert common.penalty_args(cell("hopper", algo="bc")) == []
    assert common.penalty_args(cell("ant")) == []
    rec = _record(penalty="aleatoric", penalty_coef=0.05, model_step="sample", model_terminate=True)
    assert run_all.stale_reasons(rec) == []
    assert run_all.stale_reasons(rec, cell("hopper")) == [run_all.TUNED_LAMBDA]
    assert run_all.stale_reasons({**rec, "penalty_coef": 0.0}, cell("hopper")) == []
    assert run_all.stale_reasons({**rec, "penalty_coef": 0.5}, cell("walker2d")) == [run_all.TUNED_LAMBDA]
    assert run_all.stale_reasons({**rec, "penalty_coef": 0.5, "model_terminate": False}, cell("walker2d")) == []
    assert run_all.stale_reasons(rec, cell("hopper", extra=("--penalty-coef", "0.05"))) == []


def _results_in(tmp_path, monkeypatch):
    """Points common's and run_all's results (records, stale folder) at ``tmp_path``; returns the records' folder."""
    import run_all

    cells_dir = tmp_path / "cells"
    cells_dir.mkdir()
    for mod in (common, run_all):
        monkeypatch.setattr(mod, "CELLS", str(cells_dir))
        monkeypatch.setattr(mod, "RESULTS", str(tmp_path))
    monkeypatch.setattr(run_all, "STALE", str(tmp_path / "stale"))
    return cells_dir


def test_a_record_stands_for_every_cell_whose_setting_it_ran_and_moves_to_it_when_replaced(tmp_path, monkeypatch):
    """Table 1's cell at its task's tuned lambda c and the horizon study's penalty cell at c are one
    run: either's record serves the other (``record_of`` names it); one of another lambda, seeds or
    protocol does not; a replaced record that another cell still wants moves there (``rehome``)."""
    import json

    import horizon
    import run_all
    import table1

    cells_dir = _results_in(tmp_path, monkeypatch)
    (tmp_path / common.PENALTY_SELECTION).write_text(json.dumps({"lambda": {"hopper/aleatoric/sample": {"choice": 0.05}}}))
    main = table1.cell_of("hopper", 3, "alg2_w")
    at = {float(c.extra[-1]): c for c in horizon.cells(envs=["hopper"]) if "--penalty-coef" in c.extra}
    assert set(at) == {0.0, 0.2}  # the tuned 0.05 is the main cell itself
    pen05 = common.Cell("hopper", "alg2", "w", 3, main.seeds, extra=("--penalty", "aleatoric", "--penalty-coef", "0.05"))

    def rec(coef, **kw):
        cmd = f"train.py --env hopper --algo alg2 --behaviour w --seeds 0 1 2 --preset paper --penalty-coef {coef:g}"
        return _record(seeds=[0, 1, 2], horizon=10, penalty="aleatoric", penalty_coef=coef, model_terminate=True,
                       command=kw.pop("command", cmd), **kw)

    write = lambda cell, r: (cells_dir / f"{cell.name}.json").write_text(json.dumps(r))  # noqa: E731
    write(main, rec(0.0, mean=0.42))
    write(pen05, rec(0.05, mean=0.71))
    got = common.recorded(main)
    assert got["mean"] == 0.71 and got["record_of"] == pen05.name and run_all.stale_reasons(got, main) == []
    assert common.record_name(main) == pen05.name
    assert common.recorded(at[0.0])["mean"] == 0.42 and common.record_name(at[0.0]) == main.name
    assert common.recorded(at[0.2]) is None and common.recorded(pen05)["mean"] == 0.71
    # not the same run: another protocol, other seeds, a flag of its own
    for other in (rec(0.05, mean=0.71, epochs=1000), {**rec(0.05, mean=0.71), "seeds": [0, 1, 3]},
                  rec(0.05, mean=0.71, command="train.py --env hopper --preset paper --rollouts 1000 --penalty-coef 0.05")):
        write(pen05, other)
        assert common.recorded(main)["mean"] == 0.42
        assert run_all.stale_reasons(common.recorded(main), main) == [run_all.TUNED_LAMBDA]
    # replaced: the lambda-0 record is the penalty study's lambda-0 run, so it moves there with its files
    (cells_dir / f"{pen05.name}.json").unlink()
    for folder, name in (("policies", f"{main.name}.npz"), (common.DIAGNOSE_FOLDER, main.name)):
        os.makedirs(tmp_path / folder, exist_ok=True)
        (tmp_path / folder / name).write_text("x")
    run_all.set_aside(main, [run_all.TUNED_LAMBDA])
    assert not (cells_dir / f"{main.name}.json").exists() and not (tmp_path / "stale").exists()
    assert json.loads((cells_dir / f"{at[0.0].name}.json").read_text())["mean"] == 0.42
    assert (tmp_path / "policies" / f"{at[0.0].name}.npz").exists()
    assert (tmp_path / common.DIAGNOSE_FOLDER / at[0.0].name).exists()
    assert common.recorded(at[0.0]).get("record_of") is None
    # a record no other cell wants goes to the stale folder, its diagnose (of that run) with it
    write(main, rec(0.2 + 0.3, mean=0.2))
    (tmp_path / common.DIAGNOSE_FOLDER / main.name).mkdir()
    (tmp_path / common.DIAGNOSE_FOLDER / main.name / "uncertainty.json").write_text("{}")
    run_all.set_aside(main, [run_all.TUNED_LAMBDA])
    assert (tmp_path / "stale" / f"{main.name}.json").exists()
    assert not (tmp_path / common.DIAGNOSE_FOLDER / main.name).exists()
    assert (tmp_path / "stale" / common.DIAGNOSE_FOLDER / main.name / "uncertainty.json").exists()


def test_a_set_aside_record_current_again_is_restored_with_its_own_policy(tmp_path, monkeypatch):
    """run_all.restore: a cell's set-aside record whose lambda is the tuned one again returns to
    cells/ with the policy file committed beside it and its diagnose folder; the stale record it
    replaces is set aside with its reason; nothing moves while the set-aside record is itself stale
    or the record in place is current; a record never committed comes back without a policy file
    (the replaced run's is removed, not left beside it)."""
    import json
    import subprocess

    import run_all
    import table1

    cells_dir = _results_in(tmp_path, monkeypatch)
    sel = tmp_path / common.PENALTY_SELECTION
    choose = lambda lam: sel.write_text(json.dumps({"lambda": {  # noqa: E731
        "walker2d/aleatoric/sample": {"choice": 0.2}, "walker2d/aleatoric/sample/n": {"choice": lam}}}))
    cell, other = table1.cell_of("walker2d", 3, "alg2_n"), table1.cell_of("walker2d", 10, "alg2_n")
    rec = lambda coef, mean: _record(env="walker2d", behaviour="n", seeds=[0, 1, 2], horizon=10,  # noqa: E731
                                     penalty="aleatoric", penalty_coef=coef, model_terminate=True, mean=mean,
                                     commit="abc1234")
    stale, pols, diag = tmp_path / "stale", tmp_path / "policies", tmp_path / common.DIAGNOSE_FOLDER
    for d in (stale / common.DIAGNOSE_FOLDER / cell.name, pols, diag / cell.name):
        d.mkdir(parents=True)
    git = lambda *a: subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *a], cwd=tmp_path,  # noqa: E731
                                    check=True, capture_output=True)
    git("init", "-q")
    (cells_dir / f"{cell.name}.json").write_text(json.dumps(rec(0.0, 0.78)))
    (pols / f"{cell.name}.npz").write_bytes(b"policy at lambda 0")
    git("add", "-A")
    git("commit", "-qm", "lambda 0")
    # then lambda 0.2 was chosen and its run replaced the record (the lambda-0 one set aside)
    os.replace(cells_dir / f"{cell.name}.json", stale / f"{cell.name}.json")
    (stale / common.DIAGNOSE_FOLDER / cell.name / "diagnose.json").write_text('{"of": "lambda 0"}')
    (cells_dir / f"{cell.name}.json").write_text(json.dumps(rec(0.2, 0.39)))
    (pols / f"{cell.name}.npz").write_bytes(b"policy at lambda 0.2")
    (diag / cell.name / "diagnose.json").write_text('{"of": "lambda 0.2"}')
    (stale / "reasons.json").write_text(json.dumps({cell.name: [run_all.TUNED_LAMBDA]}))
    # the uncommitted one: a set-aside lambda-0 record of the 10-trajectory cell, a lambda-0.2 run in place
    (stale / f"{other.name}.json").write_text(json.dumps(rec(0.0, 0.9)))
    (cells_dir / f"{other.name}.json").write_text(json.dumps(rec(0.2, 0.5)))
    (pols / f"{other.name}.npz").write_bytes(b"policy at lambda 0.2")
    choose(0.2)
    assert run_all.restore(["walker2d-alg2-n-*"]) == []  # the set-aside records are the stale ones
    choose(0.0)
    assert run_all.restore(["walker2d-alg2-n-e3-*"]) == [cell.name]
    assert json.loads((cells_dir / f"{cell.name}.json").read_text())["mean"] == 0.78
    assert (pols / f"{cell.name}.npz").read_bytes() == b"policy at lambda 0"
    assert json.loads((diag / cell.name / "diagnose.json").read_text()) == {"of": "lambda 0"}
    assert json.loads((stale / f"{cell.name}.json").read_text())["mean"] == 0.39
    assert json.loads((stale / common.DIAGNOSE_FOLDER / cell.name / "diagnose.json").read_text()) == {"of": "lambda 0.2"}
    assert json.loads((stale / "reasons.json").read_text())[cell.name] == [run_all.TUNED_LAMBDA]
    assert run_all.stale_reasons(common.recorded(cell), cell) == []
    assert run_all.restore(["walker2d-alg2-n-*"]) == [other.name]  # e3's record in place is current: it stays
    assert json.loads((cells_dir / f"{other.name}.json").read_text())["mean"] == 0.9
    assert not (pols / f"{other.name}.npz").exists()
    assert json.loads((cells_dir / f"{cell.name}.json").read_text())["mean"] == 0.78


def test_a_finished_run_of_another_lambda_is_not_recorded_as_the_cell(tmp_path, monkeypatch, capsys):
    """run_cell reads a finished run directory's summary as the cell's record only where it ran the
    lambda the cell runs now: a run left from before the task's lambda changed is refused by name."""
    import json

    monkeypatch.setattr(common, "RESULTS", str(tmp_path))
    monkeypatch.setattr(common, "CELLS", str(tmp_path / "cells"))
    (tmp_path / common.PENALTY_SELECTION).write_text(json.dumps({"lambda": {"hopper/aleatoric/sample": {"choice": 0.05}}}))
    cell = common.Cell("hopper", "alg2", "w", 3, (0, 1, 2), horizon=1)
    run = tmp_path / "runs" / cell.name
    run.mkdir(parents=True)
    (run / "summary.json").write_text(json.dumps(_record(penalty="aleatoric", penalty_coef=0.0, model_terminate=True)))
    assert common.run_cell(cell, str(tmp_path / "runs"), "paper") is None
    assert "ran lambda 0" in capsys.readouterr().out and not os.path.exists(common.record_path(cell))
    (run / "summary.json").write_text(json.dumps(_record(penalty="aleatoric", penalty_coef=0.05, model_terminate=True)))
    assert common.run_cell(cell, str(tmp_path / "runs"), "paper")["penalty_coef"] == 0.05
    assert os.path.exists(common.record_path(cell))


def test_a_record_of_another_lambda_than_the_tuned_one_is_marked_in_the_tables(tmp_path, monkeypatch):
    """cell_result marks (``OTHER_LAMBDA_MARK``) a penalised cell's record run at another lambda than
    its task's tuned value; a cell that sets its own lambda, or a record at the tuned one, is not."""
    import json

    monkeypatch.setattr(common, "RESULTS", str(tmp_path))
    monkeypatch.setattr(common, "CELLS", str(tmp_path / "cells"))
    (tmp_path / "cells").mkdir()
    (tmp_path / common.PENALTY_SELECTION).write_text(json.dumps({"lambda": {"hopper/aleatoric/sample": {"choice": 0.05}}}))
    tuned = common.Cell("hopper", "alg2", "w", 3, (0, 1, 2))
    own = common.Cell("hopper", "alg2", "w", 3, (0, 1, 2), extra=("--penalty", "aleatoric", "--penalty-coef", "0.0"))
    for cell, coef in ((tuned, 0.0), (own, 0.0)):
        (tmp_path / "cells" / f"{cell.name}.json").write_text(json.dumps(_record(
            seeds=[0, 1, 2], horizon=10, penalty="aleatoric", penalty_coef=coef, model_terminate=True, mean=0.4, std=0.1,
            scores=[0.4, 0.4, 0.4], command="train.py --env hopper --preset paper")))
    a = args(tmp_path)
    r, ok = common.cell_result(tuned, a, True)
    assert ok and r["lambda_tuned_now"] == 0.05 and common.OTHER_LAMBDA_MARK in common.marks(r)
    r2, _ = common.cell_result(own, a, True)
    assert "lambda_tuned_now" not in r2 and common.OTHER_LAMBDA_MARK not in common.marks(r2)
    common.write_results("t", [r, r2], "", False)
    assert "hopper 0.05" in (tmp_path / "t.md").read_text()
    (tmp_path / "cells" / f"{tuned.name}.json").write_text(json.dumps(_record(
        seeds=[0, 1, 2], horizon=10, penalty="aleatoric", penalty_coef=0.05, model_terminate=True, mean=0.7, std=0.1)))
    assert "lambda_tuned_now" not in common.cell_result(tuned, a, True)[0]


def test_before_after_penalty_fix_pairs_old_and_rerun_records_by_seed(tmp_path, monkeypatch):
    import json

    monkeypatch.setattr(common, "RESULTS", str(tmp_path))
    monkeypatch.setattr(common, "CELLS", str(tmp_path / "cells"))
    (tmp_path / "cells").mkdir()
    (tmp_path / common.COLLAPSED_U_FOLDER).mkdir()

    def put(folder, name, scores, u, seeds=(0, 1, 2), **kw):
        rec = _record(u=u, ref=2.0, seeds=list(seeds), scores=list(scores), **kw)
        rec.update(mean=sum(scores) / len(scores), std=0.0, penalty="aleatoric", penalty_coef=0.05)
        (tmp_path / folder / f"{name}.json").write_text(json.dumps(rec))

    # re-run: old record set aside with a constant U, new one tracks the state (same seeds)
    put(common.COLLAPSED_U_FOLDER, "a", [0.4, 0.5, 0.6], u=(2.0, 2.0001, 2.0))
    put("cells", "a", [0.5, 0.8, 0.6], u=(2.6, 3.0, 2.2))
    # not re-run yet: the constant-U record still in cells/
    put("cells", "b", [0.3, 0.3, 0.3], u=(2.0, 2.0, 2.0))
    # run after the fix, never set aside: not listed
    put("cells", "c", [0.3, 0.3, 0.3], u=(2.6, 3.0, 2.2))
    # re-run on other seeds: the difference is unpaired
    put(common.COLLAPSED_U_FOLDER, "d", [0.4, 0.5, 0.6], u=(2.0, 2.0, 2.0))
    put("cells", "d", [0.6, 0.7], u=(2.6, 3.0), seeds=(5, 6))
    # same seeds, other expert data (other subsets per seed): unpaired too
    put(common.COLLAPSED_U_FOLDER, "f", [0.4, 0.5, 0.6], u=(2.0, 2.0, 2.0), expert_sha256="aa")
    put("cells", "f", [0.5, 0.8, 0.6], u=(2.6, 3.0, 2.2), expert_sha256="bb")
    # re-run, and that re-run itself replaced since (cells_stale/) by a record on other seeds:
    # the paired one is the re-run, marked as replaced
    (tmp_path / common.STALE_FOLDER).mkdir()
    put(common.COLLAPSED_U_FOLDER, "g", [0.4, 0.5, 0.6], u=(2.0, 2.0, 2.0))
    put(common.STALE_FOLDER, "g", [0.6, 0.6, 0.6], u=(2.6, 3.0, 2.2))
    put("cells", "g", [0.1, 0.1], u=(2.6, 3.0), seeds=(0, 1))

    rows, md = common.before_after_penalty_fix({"a", "b", "c", "d", "e", "f", "g"})
    by = {r["cell"]: r for r in rows}
    assert sorted(by) == ["a", "b", "d", "f", "g"]
    g = by["g"]
    assert g["after"]["scores"] == [0.6, 0.6, 0.6] and not g["after_is_current"]
    assert g["after_minus_before"]["kind"] == "paired" and g["after_minus_before"]["mean"] == pytest.approx(0.1)
    assert by["a"]["after_is_current"]
    assert by["f"]["after_minus_before"]["kind"] == "unpaired: the expert data differ"
    a = by["a"]
    assert a["before"]["u_over_ref"] == pytest.approx([1.0, 1.00005, 1.0])
    assert a["after"]["u_over_ref"] == pytest.approx([1.3, 1.5, 1.1])
    d = a["after_minus_before"]
    assert d["kind"] == "paired" and d["mean"] == pytest.approx(0.4 / 3)
    # per-seed differences 0.1 / 0.3 / 0.0: the bootstrap interval lies within their range
    assert -1e-9 <= d["lo"] <= d["mean"] <= d["hi"] <= 0.3 + 1e-9
    assert by["b"]["after"] is None and by["b"]["after_minus_before"] is None
    assert by["d"]["after_minus_before"]["kind"].startswith("unpaired")
    assert by["d"]["after_minus_before"]["mean"] == pytest.approx(0.65 - 0.5)
    lines = {ln.split(" | ")[0].strip("| "): ln for ln in md if ln.startswith("| ") and not ln.startswith("| cell")}
    assert "1.0000-1.0001" in lines["a"] and "1.1000-1.5000" in lines["a"] and "+0.133" in lines["a"]
    assert "not re-run yet" in lines["b"] and "1.0000 |" in lines["b"]
    assert "(3 seeds)†" in lines["g"] and "†" not in lines["a"]
    assert all(ln.count("|") == 11 for ln in lines.values())


def test_ablations_set_a_rerun_beside_its_cell_and_name_the_changed_flags(tmp_path, monkeypatch):
    import json

    monkeypatch.setattr(common, "RESULTS", str(tmp_path))
    monkeypatch.setattr(common, "CELLS", str(tmp_path / "cells"))
    for d in ("cells", common.COLLAPSED_U_FOLDER, common.ABLATION_FOLDER):
        (tmp_path / d).mkdir()
    base = "batch.py --env walker2d --seeds 0 1 2 --run-dirs /a/x --penalty-coef 0.0 --model-finetune-lanes"

    def put(folder, name, scores, command):
        rec = _record(u=(2.6, 3.0, 2.2), ref=2.0, seeds=[0, 1, 2], scores=list(scores))
        rec.update(mean=sum(scores) / len(scores), std=0.0, penalty="aleatoric", penalty_coef=0.0, command=command)
        (tmp_path / folder / f"{name}.json").write_text(json.dumps(rec))

    put("cells", "w", [0.3, 0.4, 0.5], base)
    put(common.COLLAPSED_U_FOLDER, "w", [0.5, 0.5, 0.5], base.replace("0.0 --model-finetune-lanes", "0.05"))
    put(common.ABLATION_FOLDER, "w--capped", [0.4, 0.6, 0.5],
        base.replace("/a/x", "/b/y") + " --model-max-epochs 30 --model-finetune-epochs 3")
    rows, md = common.ablations()
    (r,) = rows
    # the run directory differs too, but it is not a setting
    assert (r["cell"], r["tag"]) == ("w", "capped")
    assert r["changed"] == "--model-max-epochs 30 --model-finetune-epochs 3"
    assert r["minus_ablated"]["kind"] == "paired" and r["minus_ablated"]["mean"] == pytest.approx(0.1)
    assert r["minus_replaced"]["mean"] == pytest.approx(0.0)
    # the cell re-run since on other expert data, its ablated record set aside in cells_stale/:
    # the ablation stays beside the record it pairs with
    (tmp_path / common.STALE_FOLDER).mkdir()
    os.replace(tmp_path / "cells" / "w.json", tmp_path / common.STALE_FOLDER / "w.json")
    rec = json.loads((tmp_path / common.STALE_FOLDER / "w.json").read_text())
    (tmp_path / "cells" / "w.json").write_text(json.dumps({**rec, "expert_sha256": "other", "scores": [0.9] * 3,
                                                           "command": base + " --epochs 2000"}))
    (r,) = common.ablations()[0]
    assert r["ablated"]["scores"] == [0.3, 0.4, 0.5] and r["minus_ablated"]["mean"] == pytest.approx(0.1)
    assert r["changed"] == "--model-max-epochs 30 --model-finetune-epochs 3"
    os.replace(tmp_path / common.STALE_FOLDER / "w.json", tmp_path / "cells" / "w.json")
    assert common.flag_difference(base, base.replace(" --model-finetune-lanes", "")) == "--model-finetune-lanes"
    assert common.flag_difference(base.replace(" --model-finetune-lanes", ""), base) == "no --model-finetune-lanes"
    assert sum(ln.startswith("| w (capped)") for ln in md) == 1
    put(common.ABLATION_FOLDER, "z--x", [0.1, 0.1, 0.1], base)  # an ablation of a cell with no record
    with pytest.raises(SystemExit, match="z--x.json: ablates cell z"):
        common.ablations()


def test_fit_summary_names_the_epochs_run_on_another_machine():
    rec = _record()
    here, cpu = rec["device"], "cpu:cpu (x86_64, 2 cores)"
    shared = {"epochs": 136, "stop": "early_stopping",
              "fit_segments": [{"epochs": [0, 89], "device": cpu}, {"epochs": [89, 136], "device": here}]}
    rec["results"]["alg2"]["model_fits"] = [
        {"epochs": 10, "stop": "max_epochs", "shared_fit": shared, "fit_segments": [{"epochs": [0, 10], "device": here}]}
        for _ in range(2)]
    assert common.fit_summary(rec) == f"shared 136 (early_stopping; epochs 0-89 on {cpu}); fine-tunes 10 (max_epochs)"
    shared["fit_segments"][0]["device"] = "not recorded"  # resumed from a snapshot written before segments were
    assert "(early_stopping; epochs 0-89 on a machine not recorded)" in common.fit_summary(rec)
    del shared["fit_segments"]  # a record from before segments were recorded
    assert common.fit_summary(rec) == "shared 136 (early_stopping); fine-tunes 10 (max_epochs)"


def test_run_all_estimate_scales_the_training_part_of_the_most_similar_record():
    import run_all

    rec = _record(epochs=1000, rollouts=5000)
    est = run_all.estimate(common.Cell("hopper", "alg2", "w", 10, (0, 1, 2)), [rec])
    # two cells in the batch: 200 s each, of which 150 s training, doubled for 2000 epochs
    assert est["s"] == 50.0 + 300.0
    assert run_all.estimate(common.Cell("hopper", "advil", "w", 10, (0, 1, 2)), [rec]) is None
    other = run_all.estimate(common.Cell("walker2d", "alg2", "w", 10, (0, 1, 2)), [rec])
    assert other["s"] == 350.0 and other["from"].startswith("hopper-alg2")
    # with the phases recorded: of the 150 s training per cell 40 s are chunk evaluations, which
    # grow with the epochs (x2) but not the rollouts (1000 -> 5000: x5); the rest grows with both
    rec = _record(epochs=1000, rollouts=1000, wall_phases_s={"train_loop": 300.0, "of_which_chunk_evals": 80.0})
    est = run_all.estimate(common.Cell("hopper", "alg2", "w", 10, (0, 1, 2)), [rec])
    assert est["s"] == 50.0 + 110.0 * 2 * 5 + 40.0 * 2


def test_run_all_plan_covers_every_table_cell_once_and_reads_records(monkeypatch, tmp_path):
    import json

    import run_all
    import table1

    cells_dir = tmp_path / "cells"
    cells_dir.mkdir()
    monkeypatch.setattr(common, "CELLS", str(cells_dir))
    monkeypatch.setattr(run_all, "CELLS", str(cells_dir))
    stale_dir = tmp_path / "stale"
    stale_dir.mkdir()
    monkeypatch.setattr(run_all, "STALE", str(stale_dir))
    current = table1.cell_of("hopper", 3, "alg2_w")
    (cells_dir / f"{current.name}.json").write_text(json.dumps(_record()))
    # a record set aside as stale still gives its cell's algorithm an estimate (its time is measured)
    advil = table1.cell_of("hopper", 3, "advil")
    (stale_dir / f"{advil.name}.json").write_text(json.dumps(_record(algo="advil")))
    (stale_dir / "reasons.json").write_text(json.dumps({advil.name: ["fewer epochs than the paper preset"]}))
    entries = run_all.plan(list(run_all.TABLES), ["hopper"])
    names = [e["cell"].name for e in entries]
    assert len(names) == len(set(names))
    by = {e["cell"].name: e for e in entries}
    assert by[current.name]["status"] == "current" and set(by[current.name]["tables"]) == {"table1", "table2", "table3",
                                                                                          "horizon"}
    # Table 1 (16) + Table 2 (3 new: its behaviour starts are Table 1's cell) + Table 3 (1 new: alg2_expert)
    # + the horizon study (6: H = 1 / 5 / 15 / 25 at the tuned lambda, H = 10 being Table 1's cell,
    # and the two other lambdas of 0 / 0.05 / 0.2 at H = 10)
    assert len(entries) == 16 + 3 + 1 + 6
    assert set(by[current.name]["tables"]) >= {"horizon"}
    missing = by[table1.cell_of("hopper", 10, "alg2_w").name]
    assert missing["status"] == "missing" and missing["estimate"]["s"] == 50.0 + 150.0
    assert by[advil.name]["status"] == "missing" and by[advil.name]["estimate"]["from"].startswith("hopper-advil-")


def test_run_all_algos_filter_runs_and_sets_aside_only_those_cells(monkeypatch, tmp_path):
    """``--run --algos bc``: only BC's stale records move aside and only BC's groups start."""
    import argparse
    import json

    import run_all
    import table1

    cells_dir = _results_in(tmp_path, monkeypatch)  # records, stale folder, policies and diagnoses all under tmp
    bc, alg2 = table1.cell_of("hopper", 3, "bc"), table1.cell_of("hopper", 3, "alg2_w")
    (cells_dir / f"{bc.name}.json").write_text(json.dumps(_record(algo="bc", expert="hopper_expert_det_50_seed0_x.npz")))
    (cells_dir / f"{alg2.name}.json").write_text(json.dumps(_record(epochs=1000)))
    started = []
    monkeypatch.setattr(run_all, "run_group", lambda cells, *a: started.append([c.algo for c in cells]) or 0)
    entries = run_all.plan(["table1"], ["hopper"])
    args = argparse.Namespace(budget_s=1e9, concurrency=1, train_args="", runs_root=str(tmp_path / "runs"), algos=["bc"])
    run_all.run(entries, args)
    assert started and all(set(g) == {"bc"} for g in started)
    assert sorted(os.listdir(tmp_path / "stale")) == sorted([f"{bc.name}.json", "reasons.json"])
    assert (cells_dir / f"{alg2.name}.json").exists()  # the alg2 record stays: not selected
    # only the n data's cells: the alg2 w group does not start
    started.clear()
    run_all.run(run_all.plan(["table1"], ["hopper"]), argparse.Namespace(**{**vars(args), "algos": None, "behaviours": ["n"]}))
    assert started and all(set(g) == {"alg2"} for g in started) and (cells_dir / f"{alg2.name}.json").exists()
    # no budget: the alg2 group does not start, so its stale record stays in the tables
    started.clear()
    run_all.run(run_all.plan(["table1"], ["hopper"]), argparse.Namespace(**{**vars(args), "algos": None, "budget_s": 0}))
    assert started == [] and (cells_dir / f"{alg2.name}.json").exists()
    # cells by name: only the matching group starts
    started.clear()
    run_all.run(run_all.plan(["table1"], ["hopper"]),
                argparse.Namespace(**{**vars(args), "algos": None, "cells": ["hopper-alg2-n-*"]}))
    assert started == [["alg2"] * 4] and (cells_dir / f"{alg2.name}.json").exists()
    args.algos = None
    started.clear()
    run_all.run(run_all.plan(["table1"], ["hopper"]), args)
    assert any("alg2" in g for g in started)


def test_run_all_ablation_runs_current_cells_beside_their_records(monkeypatch, tmp_path):
    """``--run --ablation TAG``: the selected cells run whatever their status, with the tag (their
    records go to cells_ablation/<cell>--TAG.json), nothing is set aside, and a cell whose
    ablation record exists does not run again."""
    import argparse
    import json

    import run_all
    import table1

    cells_dir = _results_in(tmp_path, monkeypatch)
    alg2 = table1.cell_of("hopper", 3, "alg2_w")
    (cells_dir / f"{alg2.name}.json").write_text(json.dumps(_record(epochs=2000, expert="hopper_expert-sampled_50.npz")))
    started = []
    monkeypatch.setattr(run_all, "run_group", lambda cells, *a: started.append(([c.name for c in cells], a[-1])) or 0)
    args = argparse.Namespace(budget_s=1e9, concurrency=1, train_args="--expert-demos deterministic",
                              runs_root=str(tmp_path / "runs"), algos=["alg2"], behaviours=["w"], ablation="det-demos")
    run_all.run(run_all.plan(["table1"], ["hopper"]), args)
    (group, tag), = [g for g in started if alg2.name in g[0]]
    assert tag == "det-demos" and not (tmp_path / "stale").exists()
    assert common.record_path(alg2, "det-demos") == str(tmp_path / common.ABLATION_FOLDER / f"{alg2.name}--det-demos.json")
    assert common.record_path(alg2) == str(cells_dir / f"{alg2.name}.json")
    os.makedirs(tmp_path / common.ABLATION_FOLDER)
    open(common.record_path(alg2, "det-demos"), "w").write(json.dumps(_record()))
    started.clear()
    run_all.run(run_all.plan(["table1"], ["hopper"]), args)
    assert all(alg2.name not in g for g, _ in started)
    with pytest.raises(SystemExit):
        run_all.main(["--plan", "--ablation", "x"])
    with pytest.raises(SystemExit):
        run_all.main(["--run", "--ablation", "a--b", "--train-args", "--epochs 5"])


def test_ordering_row_reads_the_bootstrap_interval_of_the_difference():
    import numpy as np

    rng = np.random.default_rng(0)
    high, low = {"scores": list(0.8 + 0.05 * rng.normal(size=5))}, {"scores": list(0.2 + 0.05 * rng.normal(size=20))}
    noisy = {"scores": list(0.25 + 0.5 * rng.normal(size=5))}
    assert common.ordering_row("", high, low, 0.9, 0.3).endswith("agrees") and "ours yes" in common.ordering_row(
        "", high, low, 0.9, 0.3)
    assert "ours no" in common.ordering_row("", low, high, 0.9, 0.3) and common.ordering_row(
        "", low, high, 0.9, 0.3).endswith("disagrees")
    assert "ours tie" in common.ordering_row("", noisy, low, 0.9, 0.3)
    assert common.ordering_row("", high, None, 0.9, 0.3).endswith("ours not run")
    d, lo, hi = common.diff_bootstrap([1.0, 1.0, 1.0], [0.0, 0.0])
    assert (d, lo, hi) == (1.0, 1.0, 1.0)


def test_bc_drift_nearest_distance_and_leaving_run():
    import numpy as np

    import bc_drift

    rng = np.random.default_rng(0)
    ref = rng.standard_normal((300, 4))
    x = np.concatenate([ref[:5] + 1e-3, ref[:5] + 10.0])
    brute = np.sqrt(((x[:, None] - ref[None]) ** 2).sum(-1)).min(1)
    assert np.allclose(bc_drift.nearest_distance(x, ref, chunk=3), brute, atol=1e-6)
    assert (bc_drift.nearest_distance(x, ref)[:5] < 0.01).all() and (bc_drift.nearest_distance(x, ref)[5:] > 5).all()
    flags = np.array([0, 1, 1, 0, 1, 1, 1, 0], bool)
    assert bc_drift.first_sustained(flags, 3) == 4 and bc_drift.first_sustained(flags, 4) == -1


def test_model_step_comparison_is_paired_and_flags_unequal_fits():
    """model_step.py: the difference is per seed (elite_mean - sample) and the record says
    when the arms' model fits (or BC) differ, so an unpaired comparison cannot pass as paired."""
    import model_step

    arm = lambda scores, mse, bc: {"scores": scores, "holdout_mse_elites": mse, "penalty_ref": [1.0, 1.0, 1.0],  # noqa: E731
                                   "bc_scores": bc}
    same = model_step.compare("hopper", {"sample": arm([0.2, 0.4, 0.6], [0.1, 0.2, 0.3], [0.1] * 3),
                                         "elite_mean": arm([0.3, 0.4, 0.9], [0.1, 0.2, 0.3], [0.1] * 3)})
    assert same["same_model_fits"] and same["bc_identical"]
    assert same["elite_mean_minus_sample"] == pytest.approx(0.4 / 3)
    assert same["pairs_favouring_elite_mean"] == 2
    lo, hi = same["interval95"]
    assert 0.0 <= lo <= same["elite_mean_minus_sample"] <= hi <= 0.3 + 1e-9
    other = model_step.compare("hopper", {"sample": arm([0.2] * 3, [0.1, 0.2, 0.3], [0.1] * 3),
                                          "elite_mean": arm([0.2] * 3, [0.1, 0.2, 0.31], [0.2] * 3)})
    assert not other["same_model_fits"] and not other["bc_identical"]


def test_select_penalty_lambda_takes_the_smallest_near_best_and_reports_u_over_ref(tmp_path):
    """select_penalty.py lambda: the best mean final score wins, a smaller lambda within 0.01 of
    it wins over it; the record and the markdown give U / U_ref per seed from the tune runs."""
    import json

    import select_penalty

    seeds = [10, 11]
    finals = {0.0: 0.10, 0.05: 0.295, 0.2: 0.30, 0.5: 0.02}
    tune = {"config": {"env": "walker2d", "penalty": "aleatoric", "model_step": "sample", "preset": "quick",
                       "seeds": seeds, "epochs": 200},
            "model_fits": [{"penalty_ref": 2.0}, {"penalty_ref": 4.0}],
            "summary": [{"penalty_coef": lam, "bc_coef": 2.0, "final_mean": f, "final_std": 0.0, "minus_bc_mean": f - 0.1}
                        for lam, f in finals.items()],
            "runs": [{"penalty_coef": lam, "seed": s, "uncertainty_mean": [9.0, 3.0 - lam],
                      "terminated_frac": [0.0, lam + s / 100], "reward_mean": [0.5, 0.25 - lam]} for lam in finals for s in seeds],
            "bc_scores": {"0.3": [0.1, 0.1]}, "commit": "abc", "device": "cpu", "wall_s": 1.0}
    path = tmp_path / "tune.json"
    path.write_text(json.dumps(tune))
    out = tmp_path / "sel.json"
    assert select_penalty.main(["lambda", "--tune-files", str(path), "--out", str(out)]) == "walker2d=0.05"
    rec = json.loads(out.read_text())["lambda"]["walker2d/aleatoric/sample/quick"]
    assert rec["choice"] == 0.05 and rec["preset"] == "quick"
    row = next(r for r in rec["grid"] if r["penalty_coef"] == 0.2)
    assert row["u_over_ref_last"] == pytest.approx([2.8 / 2.0, 2.8 / 4.0])
    md = (tmp_path / "sel_lambda.md").read_text()
    assert "| walker2d/aleatoric/sample/quick | quick, 200 | 0.05 | 2.0 | 0.295 ± 0.000 |" in md and "1.40 / 0.70" in md
    assert "| walker2d/aleatoric/sample/quick | | BC | | 0.100 |" in md
    # per seed, the fraction of model rollouts that terminated and the mean PPO reward (last chunk)
    assert row["terminated_frac_last"] == pytest.approx([0.3, 0.31]) and row["reward_mean_last"] == pytest.approx([0.05, 0.05])
    assert "| 1.40 / 0.70 | 0.30 / 0.31 | 0.05 / 0.05 |" in md
    # fixed-horizon model rollouts (--no-model-terminate) are a separate choice beside it
    tune["config"]["model_terminate"] = False
    path.write_text(json.dumps(tune))
    select_penalty.main(["lambda", "--tune-files", str(path), "--out", str(out)])
    assert set(json.loads(out.read_text())["lambda"]) == {"walker2d/aleatoric/sample/quick",
                                                           "walker2d/aleatoric/sample/quick/no-terminate"}
    # the same grid both ways: a tie keeps the rule (the default)
    assert json.loads(out.read_text())["termination"]["walker2d/aleatoric/sample/quick"]["choice"] == "terminate"
    # a later run past the grid's edge (same seeds and setting) merges into the same choice
    wide = dict(tune, summary=[{"penalty_coef": 1.0, "bc_coef": 2.0, "final_mean": 0.35, "final_std": 0.0,
                                "minus_bc_mean": 0.25}],
                runs=[{"penalty_coef": 1.0, "seed": s, "uncertainty_mean": [9.0, 2.0]} for s in seeds],
                config=dict(tune["config"], penalty_coefs=[1.0]), commit="def", wall_s=2.0)
    wpath = tmp_path / "wide.json"
    wpath.write_text(json.dumps(wide))
    assert select_penalty.main(["lambda", "--tune-files", str(path), str(wpath), "--out", str(out)]) == "walker2d=1.0"
    rec = json.loads(out.read_text())["lambda"]["walker2d/aleatoric/sample/quick/no-terminate"]
    assert sorted(r["penalty_coef"] for r in rec["grid"]) == [0.0, 0.05, 0.2, 0.5, 1.0]
    assert rec["source"] == ["tune.json", "wide.json"] and {r["commit"] for r in rec["grid"]} == {"abc", "def"}
    # with the rule (0.05: 0.295) against the fixed horizon (1.0: 0.35): the fixed horizon beats it by > 0.01
    term = json.loads(out.read_text())["termination"]["walker2d/aleatoric/sample/quick"]
    assert term["choice"] == "no-terminate" and term["terminate"]["lambda"] == 0.05 and term["no-terminate"]["lambda"] == 1.0
    assert "| walker2d/aleatoric/sample/quick | 0.05, 0.295 ± 0.000 | 1, 0.350 ± 0.000 (0 / 0.05 / 0.2 / 0.5 / 1) | no-terminate |" in (
        tmp_path / "sel_lambda.md").read_text()
    assert "| walker2d/aleatoric/sample/quick/no-terminate | quick, 200 | 1 | 2.0 | 0.350 ± 0.000 |" in (
        tmp_path / "sel_lambda.md").read_text()
    # refused: a different BC baseline (the runs do not reproduce each other), another setting, a repeated lambda
    for bad, match in ((dict(wide, bc_scores={"0.3": [0.1, 0.2]}), "BC scores differ"),
                       (dict(wide, config=dict(wide["config"], epochs=300)), "differ in config"),
                       (dict(wide, summary=[dict(wide["summary"][0], penalty_coef=0.5)]), "repeats lambda"),
                       # tune_alg2.py's progress file of a sweep stopped early (what a glob of the results can catch)
                       ({"complete": False, "epochs_done": 700, "epochs": 2000, "curves": []}, "stopped at epoch 700 of 2000")):
        wpath.write_text(json.dumps(bad))
        before = out.read_text()
        with pytest.raises(SystemExit, match=match):
            select_penalty.main(["lambda", "--tune-files", str(path), str(wpath), "--out", str(out)])
        assert out.read_text() == before  # nothing recorded


def test_model_termination_pairs_the_arms_and_reports_rollout_metrics(tmp_path):
    """model_termination.py: per lambda and chunk, the terminated fraction, reward and U / U_ref of
    the model rollouts from two paired tune records; unpaired or mislabelled records are refused."""
    import json

    import model_termination

    def tune(terminate: bool, term: float):
        runs = [{"penalty_coef": lam, "seed": 10, "final_score": 0.3 - lam, "curve": [0.2, 0.25],
                 "uncertainty_mean": [4.0, 2.0], "terminated_frac": [term * lam, 2 * term * lam], "valid_frac": [1.0, 0.9],
                 "reward_mean": [0.1 - lam, 0.2 - lam], "disc_score_mean": [0.1, 0.2]} for lam in (0.0, 0.5)]
        return {"config": {"env": "hopper", "seeds": [10], "preset": "quick", "epochs": 50, "penalty": "aleatoric",
                           "expert_trajs": 3, "model_terminate": terminate},
                "model_fits": [{"penalty_ref": 2.0}], "runs": runs, "eval_epochs": [25, 50], "command": "c",
                "commit": "abcdef1234567", "device": "cpu", "wall_s": 1.0, "bc_scores": {"0.3": [0.1]}}

    on, off = tmp_path / "on.json", tmp_path / "off.json"
    on.write_text(json.dumps(tune(True, 0.4)))
    off.write_text(json.dumps(tune(False, 0.0)))
    out = str(tmp_path / "mt")
    rec = model_termination.main(["--on", str(on), "--off", str(off), "--out", out])
    d = rec["arms"]["on"]["lambda"]["0.5"]
    assert d["terminated_frac"] == pytest.approx([0.2, 0.4]) and d["u_over_ref"] == pytest.approx([2.0, 1.0])
    md = open(out + ".md").read()
    assert "| on | 0.5 | 50 | 0.400 | 0.900 | -0.300 | 0.200 | 1.00 | 0.250 |" in md
    assert "| off | 0.5 | 50 | 0.000 |" in md and "| on | 0.5 | final | | | | | | -0.200 |" in md
    with pytest.raises(SystemExit, match="expected True"):  # the arms swapped
        model_termination.main(["--on", str(off), "--off", str(on), "--out", out])
    t = tune(False, 0.0)
    t["config"]["seeds"] = [11]
    off.write_text(json.dumps(t))
    with pytest.raises(SystemExit, match="paired"):
        model_termination.main(["--on", str(on), "--off", str(off), "--out", out])


def test_reward_terms_tabulates_the_spread_of_score_and_penalty(tmp_path):
    """reward_terms.py: per lambda and chunk, the per-step spread of score and penalty, their
    correlation and the rollout-sum spreads with their ratio; a record without them is refused."""
    import json

    import reward_terms

    runs = [{"penalty_coef": lam, "seed": s, "final_score": 0.3 - lam, "curve": [0.2, 0.25], "uncertainty_mean": [4.0, 2.0],
             "disc_score_mean": [0.4, 0.5], "disc_score_std": [0.1, 0.2], "penalty_mean": [lam, lam / 2],
             "penalty_std": [lam / 4, lam / 8], "score_penalty_corr": [-0.5 * s / 10, 0.0],
             "rollout_score_std": [0.5, 0.4], "rollout_penalty_std": [lam, 2 * lam * s / 10],
             "reward_mean": [0.4 - lam, 0.5 - lam / 2], "terminated_frac": [0.05, 0.1 + lam]}
            for lam in (0.0, 0.5) for s in (10, 12)]
    tune = {"config": {"env": "hopper", "seeds": [10, 12], "preset": "quick", "epochs": 50, "penalty": "aleatoric"},
            "model_fits": [{"penalty_ref": 2.0}, {"penalty_ref": 4.0}], "runs": runs, "eval_epochs": [25, 50],
            "command": "c", "commit": "abcdef1234567", "device": "cpu", "wall_s": 1.0, "bc_scores": [0.1, 0.2]}
    f = tmp_path / "t.json"
    f.write_text(json.dumps(tune))
    out = str(tmp_path / "rt")
    rec = reward_terms.main(["--tune", str(f), str(f), "--out", out])
    assert len(rec["records"]) == 2
    d = rec["records"][0]["lambda"]["0.5"]
    assert d["u_over_ref"] == pytest.approx([1.5, 0.75])  # seed 10: 4/2, 2/2; seed 12: 4/4, 2/4
    assert d["score_penalty_corr"] == pytest.approx([-0.55, 0.0]) and d["rollout_penalty_std"] == pytest.approx([0.5, 1.1])
    md = open(out + ".md").read()
    assert "| 0.5 | 50 | 0.500 | 0.200 | 0.250 | 0.062 | +0.00 | 0.400 | 1.100 | 2.75 | +0.250 | 0.600 | 0.75 | 0.250 |" in md
    assert "| 0 | 25 |" in md and "| 0.5 | final | | | | | | | | | | | | -0.200 |" in md
    assert md.count("## hopper, penalty aleatoric") == 2
    del tune["runs"][0]["penalty_std"]
    f.write_text(json.dumps(tune))
    with pytest.raises(SystemExit, match="penalty_std"):
        reward_terms.main(["--tune", str(f), "--out", out])


def test_protocol_fit_rows_pair_the_capped_and_early_stopped_records():
    """protocol.fit_rows: one row per (env, fraction) where both the old GPU cells' capped fit
    and the paper preset's early-stopped fit were measured on the same data; a record with
    other model settings or another demonstration kind is not paired; a capped / early pair under
    other shared settings (the CPU's shorter epochs) is a separate change that leaves the GPU
    measurement pending."""
    import protocol

    def rec(env, model_args, errs, demos="sampled"):
        rows = [{"frac": f, "error": {"expert_heldout": {"mean": e}, "behaviour_heldout": {"mean": e / 2}},
                 "per_seed": [{"fit": {"epochs": 7, "stop": "early_stop"}}], "shared_fit": {"epochs": 41, "stop": "early_stop"}}
                for f, e in errs.items()]
        return {"env": env, "behaviour": "w", "expert_trajs": 3, "expert_demos": demos, "model_args": model_args,
                "rows": rows, "command": "c", "commit": "k", "device": "d", "wall_s": 1.0}

    ft = [rec("hopper", protocol.CAPPED_FIT, {0.0: 0.4, 0.1: 0.3}), rec("hopper", {}, {0.0: 0.2, 0.1: 0.1}),
          rec("walker2d", {"model_max_epochs": 20}, {0.0: 2.0}), rec("walker2d", {}, {0.0: 1.0}),
          rec("walker2d", protocol.CAPPED_FIT, {0.0: 3.0}, demos="deterministic"),
          rec("walker2d", {"model_max_epochs": 20, "model_finetune_epochs": 3, "model_steps_per_epoch": 500}, {0.0: 2.5}),
          rec("walker2d", {"model_steps_per_epoch": 500}, {0.0: 1.5}),
          rec("walker2d", {"model_steps_per_epoch": 400}, {0.0: 1.4})]
    rows = protocol.fit_rows(ft)
    assert [(r["env"], r["change"], r["tuning_seeds"]["before"], r["tuning_seeds"]["after"]) for r in rows] == [
        ("hopper", protocol.FIT_CHANGE, 0.4, 0.2), ("hopper", protocol.FIT_CHANGE, 0.3, 0.1),
        ("walker2d", protocol.FIT_SHORT, 2.5, 1.5)]
    assert rows[0]["before"] == "--model-max-epochs 30 --model-finetune-epochs 3"
    assert "--model-steps-per-epoch 500" in rows[2]["setting"] and "steps-per-epoch" not in rows[2]["before"]
    assert rows[1]["tuning_seeds"]["behaviour_after"] == 0.05
    assert "shared fit 41 epochs, early_stop" in rows[0]["after"] and "no fit stopped early" not in rows[0]["after"]
    for r in ft[6]["rows"]:  # every fit of the short-epoch record ran to its cap
        r["shared_fit"], r["per_seed"] = {"epochs": 200, "stop": "max_epochs"}, [{"fit": {"epochs": 10, "stop": "max_epochs"}}]
    assert protocol.fit_rows(ft)[2]["after"].endswith("no fit stopped early, all ran to their caps")


def test_protocol_fit_score_rows_pair_capped_and_early_stopped_tunes():
    """protocol.fit_score_rows: a capped / uncapped pair of tune_alg2 records with every other
    setting equal gives one row per grid point with the per-seed paired differences; the paper
    preset's pair (CAPPED_FIT, 1000 epochs) is the change that retires the pending GPU entry; a
    record with other settings is not paired."""
    import protocol

    def tune(env, stop, scores, epochs=1000, steps=None, lam=0.0):
        cfg = {"env": env, "expert_trajs": 3, "expert_demos": "sampled", "seeds": [10, 11, 12], "preset": "paper",
               "epochs": epochs, "model_steps_per_epoch": steps, "model_max_epochs": None, "model_finetune_epochs": None,
               "out": f"/x/{env}_{stop}.json"}
        if stop:
            cfg.update(protocol.CAPPED_FIT if stop == "paper" else {"model_max_epochs": 20, "model_finetune_epochs": 3})
        runs = [{"policy_std": 0.3, "penalty_coef": lam, "bc_coef": 2.0, "seed": s, "final_score": v}
                for s, v in zip(cfg["seeds"], scores)]
        return {"config": cfg, "runs": runs, "bc_scores": {"0.3": [0.2, 0.3, 0.4]},
                "model_fits": [{"epochs": 9, "stop": "early_stopping"}] * 3,
                "command": "c", "commit": "k", "device": "d", "wall_s": 1.0}

    tunes = [tune("hopper", "paper", [0.5, 0.6, 0.7]), tune("hopper", None, [0.6, 0.6, 0.9]),
             tune("walker2d", "short", [0.2, 0.2, 0.2], epochs=200, steps=500),
             tune("walker2d", None, [0.3, 0.1, 0.2], epochs=200, steps=500),
             tune("walker2d", None, [0.9, 0.9, 0.9], epochs=300, steps=500)]  # no capped twin
    rows = protocol.fit_score_rows(tunes)
    assert [(r["env"], r["change"]) for r in rows] == [("hopper", protocol.SCORE_CHANGE), ("walker2d", protocol.SCORE_SHORT)]
    h, w = rows[0]["tuning_seeds"], rows[1]["tuning_seeds"]
    assert h["before"] == pytest.approx(0.6) and h["after"] == pytest.approx(0.7) and h["paired_diff"] == [0.1, 0.0, 0.2]
    assert h["bc"] == pytest.approx(0.3) and w["paired_diff"] == [0.1, -0.1, 0.0]
    assert rows[0]["before"] == "--model-max-epochs 30 --model-finetune-epochs 3"
    assert "--model-steps-per-epoch 500" in rows[1]["setting"] and "200 epochs" in rows[1]["setting"]
    assert "9 (early_stopping)" in rows[0]["after"] and "no fit stopped early" not in rows[0]["after"]
    tunes[3]["model_fits"] = [{"epochs": 10, "stop": "max_epochs", "shared_fit": {"epochs": 200, "stop": "max_epochs"}}] * 3
    assert protocol.fit_score_rows(tunes)[1]["after"] == ("the preset's early-stopping rule (shared fit 200 epochs, max_epochs; "
                                                          "fine-tunes 10 (max_epochs), 10 (max_epochs), 10 (max_epochs)); "
                                                          "no fit stopped early, all ran to their caps")
    md = protocol.markdown(rows, [], {"command": "c", "commit": "k", "device": "d", "wall_s": 1.0})
    assert "0.600 → 0.700 (per seed +0.100, +0.000, +0.200; BC 0.300)" in md


def test_protocol_demo_rows_pair_the_two_demonstration_kinds_on_one_scale():
    """protocol.demo_rows: a deterministic / sampled pair of tune_alg2 records with every other
    setting equal gives one row per grid point; the sampled arm's scores are put on the
    deterministic arm's references (its returns re-normalised), the BC of both arms is given,
    and a record with another setting is not paired."""
    import protocol

    def tune(demos, scores, expert, epochs=200, preset="quick"):
        cfg = {"env": "hopper", "expert_trajs": 3, "expert_demos": demos, "seeds": [10, 11], "preset": preset,
               "epochs": epochs, "out": f"/x/{demos}.json"}
        runs = [{"policy_std": 0.3, "penalty_coef": 0.0, "bc_coef": 2.0, "seed": s, "final_score": v}
                for s, v in zip(cfg["seeds"], scores)]
        return {"config": cfg, "runs": runs, "bc_scores": {"0.3": [0.1, 0.3]}, "reference_returns":
                {"expert": expert, "random": 0.0}, "command": "c", "commit": "k", "device": "d", "wall_s": 1.0}

    # sampled arm's reference 3000 against the deterministic 4000: its 0.8 is a return of 2400, 0.6 here
    tunes = [tune("deterministic", [0.5, 0.7], 4000.0), tune("sampled", [0.8, 0.4], 3000.0),
             tune("sampled", [0.9, 0.9], 3000.0, epochs=300)]
    (row,) = protocol.demo_rows(tunes)
    t = row["tuning_seeds"]
    assert row["change"] == protocol.DEMO_SHORT and row["before"] == "deterministic actions"
    assert t["before"] == pytest.approx(0.6) and t["paired_diff"] == [0.1, -0.4]
    assert t["after"] == pytest.approx((0.6 + 0.3) / 2)
    assert t["bc_before"] == pytest.approx(0.2) and t["bc"] == pytest.approx(0.15)
    assert "own references (expert 3000): 0.600" in row["note"]
    tunes = [tune("deterministic", [0.5, 0.7], 4000.0, epochs=2000, preset="paper"),
             tune("sampled", [0.8, 0.4], 3000.0, epochs=2000, preset="paper")]
    assert protocol.demo_rows(tunes)[0]["change"] == protocol.DEMO_CHANGE
    md = protocol.markdown(protocol.demo_rows(tunes), [], {"command": "c", "commit": "k", "device": "d", "wall_s": 1.0})
    assert "BC 0.200 → 0.150)" in md and "own references" in md


def test_protocol_rollout_rows_pair_advil_runs_differing_only_in_rollouts(tmp_path, monkeypatch):
    """summarise_runs.py keeps each run's config.json; protocol.rollout_rows pairs a 1000- and a
    5000-rollout advil run whose configs differ in nothing else (per-seed paired differences,
    BC beside them); the paper preset at 1000 epochs is the change that retires the pending
    entry, a shorter pair the shortened-epoch row; a run with another setting is not paired."""
    import json

    import numpy as np
    import protocol
    import summarise_runs

    def run_dir(name, rollouts, scores, epochs=200, env="hopper", horizon=10):
        cfg = {"algo": "advil", "env": env, "behaviour": "w", "expert_trajs": 3, "expert_demos": "sampled",
               "preset": "paper", "epochs": epochs, "horizon": horizon, "policy_std": 0.3, "rollouts": rollouts,
               "seeds": [10, 11, 12]}
        summary = {"env": env, "algo": "advil", "behaviour": "w", "expert_trajs": 3, "epochs": epochs,
                   "horizon": horizon, "seeds": [10, 11, 12], "scores": scores, "mean": float(np.mean(scores)),
                   "std": float(np.std(scores)), "results": {"advil": {"evals": []}, "bc": {"scores": [0.1, 0.2, 0.3]}},
                   "command": "c", "commit": "k", "device": "d", "wall_s": 1.0}
        rd = tmp_path / name
        rd.mkdir()
        (rd / "summary.json").write_text(json.dumps(summary))
        (rd / "config.json").write_text(json.dumps(cfg))
        return str(rd)

    dirs = [run_dir("h1k", 1000, [0.5, 0.6, 0.7]), run_dir("h5k", 5000, [0.6, 0.6, 0.9]),
            run_dir("w1k", 1000, [0.2, 0.2, 0.2], epochs=1000, env="walker2d"),
            run_dir("w5k", 5000, [0.3, 0.1, 0.2], epochs=1000, env="walker2d"),
            run_dir("w5k_h5", 5000, [0.9, 0.9, 0.9], epochs=1000, env="walker2d", horizon=5)]  # no 1000 twin
    monkeypatch.setattr(summarise_runs, "RESULTS", str(tmp_path))
    monkeypatch.setattr(sys, "argv", ["summarise_runs.py", "advil_rollouts", *dirs])
    summarise_runs.main()
    runs = json.loads((tmp_path / "advil_rollouts.json").read_text())
    assert runs[0]["config"]["rollouts"] == 1000
    rows = protocol.rollout_rows(runs)
    assert [(r["env"], r["change"]) for r in rows] == [("hopper", protocol.ROLLOUT_SHORT), ("walker2d", protocol.ROLLOUT_CHANGE)]
    h, w = rows[0]["tuning_seeds"], rows[1]["tuning_seeds"]
    assert h["before"] == pytest.approx(0.6) and h["after"] == pytest.approx(0.7) and h["paired_diff"] == [0.1, 0.0, 0.2]
    assert h["bc"] == pytest.approx(0.2) and w["paired_diff"] == [0.1, -0.1, 0.0]
    assert rows[0]["before"] == "--rollouts 1000" and "200 epochs" in rows[0]["setting"]
    assert "simulator MJX" in rows[0]["setting"]  # no true_env_sim in the record: an MJX run
    # a pair whose arms stepped different simulators (auto on a CPU and on a GPU) is not paired
    runs[1]["true_env_sim"] = "mujoco"
    assert [r["env"] for r in protocol.rollout_rows(runs)] == ["walker2d"]
    runs[0]["true_env_sim"] = "mujoco"
    again = protocol.rollout_rows(runs, "advil_rollouts_cpu.json")
    assert "simulator C MuJoCo" in again[0]["setting"] and again[0]["runs"][0]["source"] == "advil_rollouts_cpu.json"
    # a third task's pair makes its own row
    cheetah = [{**r, "env": "halfcheetah", "command": r["command"] + " hc", "config": {**r["config"], "env": "halfcheetah"}}
               for r in runs[:2]]
    assert [r["env"] for r in protocol.rollout_rows(runs + cheetah)] == ["hopper", "walker2d", "halfcheetah"]
    pending = [x for x in protocol.PENDING if x["change"] == protocol.ROLLOUT_CHANGE]
    assert pending and pending[0]["done_by_rows"] == protocol.ROLLOUT_CHANGE


def test_summarise_runs_merge_keeps_rows_of_runs_no_longer_on_disk(tmp_path, monkeypatch):
    """--merge keeps the earlier file's rows and replaces the one whose command is re-summarised;
    without it the file holds only the runs named; a file that is not a list of rows is refused."""
    import json

    import summarise_runs

    def run_dir(name, score):
        s = {"env": "hopper", "algo": "advil", "seeds": [10], "scores": [score], "mean": score, "std": 0.0,
             "results": {}, "command": f"train --run-dir {name}", "commit": "k", "device": "d", "wall_s": 1.0}
        rd = tmp_path / name
        rd.mkdir(exist_ok=True)
        (rd / "summary.json").write_text(json.dumps(s))
        return str(rd)

    monkeypatch.setattr(summarise_runs, "RESULTS", str(tmp_path))
    out = tmp_path / "rows.json"

    def summarise(*args):
        monkeypatch.setattr(sys, "argv", ["summarise_runs.py", "rows", *args])
        summarise_runs.main()
        return [(r["command"].split()[-1], r["mean"]) for r in json.loads(out.read_text())]

    assert summarise(run_dir("a", 0.1), run_dir("b", 0.2)) == [("a", 0.1), ("b", 0.2)]
    assert summarise(run_dir("b", 0.3), run_dir("c", 0.4), "--merge") == [("a", 0.1), ("b", 0.3), ("c", 0.4)]
    assert summarise(run_dir("c", 0.5)) == [("c", 0.5)]
    out.write_text(json.dumps({"not": "rows"}))
    with pytest.raises(SystemExit, match="rows.json: expected a list of rows"):
        summarise(run_dir("c", 0.5), "--merge")


def test_diagnose_facts_reads_the_three_reports(tmp_path, monkeypatch):
    """common.diagnose_facts: None without reports; with them, the rollout errors, U's rank
    correlation and the per-policy true errors, the discriminator's AUC against the trained
    policy and its episode ranking, each from its own file."""
    import json

    monkeypatch.setattr(common, "RESULTS", str(tmp_path))
    name = "hopper-alg2-w-e3-behaviour-h10"
    assert common.diagnose_facts(name) is None
    d = tmp_path / common.DIAGNOSE_FOLDER / name
    d.mkdir(parents=True)
    (d / "diagnose.json").write_text(json.dumps({"one_step_error": [0.1, 0.2, 0.4], "open_loop_error": [0.1, 0.3, 0.9]}))
    err = lambda m: {"error": {"mean": m}}  # noqa: E731
    (d / "uncertainty.json").write_text(json.dumps({
        "acceptance": {"spearman": 0.81}, "policies": {"bc": err(0.3), "alg2": err(0.25), "random": err(0.5)},
        "sets": {"expert_heldout": err(0.2), "behaviour_heldout": err(0.05)}}))
    (d / "discriminator.json").write_text(json.dumps({
        "spearman_episode_reward_return": 0.9, "groups": {"bc": {"auc_expert_vs_group": 0.7},
                                                         "alg2": {"auc_expert_vs_group": 0.66},
                                                         "alg2 + noise 0.3": {"auc_expert_vs_group": 0.74}}}))
    facts = common.diagnose_facts(name)
    assert "3-step rollouts 0.100 -> 0.400, open-loop 0.900" in facts
    assert "Spearman(U, true error) 0.81" in facts and "alg2 / bc transitions 0.250 / 0.300" in facts
    assert "held-out expert transitions 0.200 (held-out behaviour transitions 0.050)" in facts
    assert "expert vs alg2 states 0.66" in facts and "Spearman 0.90" in facts
    (d / "diagnose.json").unlink(), (d / "discriminator.json").unlink()
    assert common.diagnose_facts(name).startswith("Spearman(U, true error) 0.81")
    # a report of an exported policy counts only while that policy is the cell's
    from mboil_jax.util.io import file_sha256

    (tmp_path / "policies").mkdir()
    pol = tmp_path / "policies" / f"{name}.npz"
    pol.write_bytes(b"the policy it measured")
    rep = json.loads((d / "uncertainty.json").read_text())
    (d / "uncertainty.json").write_text(json.dumps({**rep, "source": {"policy_sha256": file_sha256(str(pol))}}))
    assert common.diagnose_facts(name).startswith("Spearman(U, true error) 0.81")
    pol.write_bytes(b"the re-run cell's policy")
    assert common.diagnose_facts(name) is None


def test_disagreements_lists_cells_outside_the_paper_spread_and_disagreeing_orderings(tmp_path, monkeypatch):
    """table1.disagreements: a cell 0.1 or more below the paper's mean - std is listed, one
    within the spread is not, an ordering opposite to the paper's is listed, and a task with
    neither says so."""
    import table1

    monkeypatch.setattr(common, "RESULTS", str(tmp_path))
    monkeypatch.setattr(common, "CELLS", str(tmp_path / "cells"))
    ref = {env: {str(n): {c: [0.5, 0.1] for c in table1.COLUMNS} for n in table1.TRAJS} for env in table1.ENVS}
    ref["hopper"]["3"]["alg2_w"], ref["hopper"]["3"]["bc"] = [0.8, 0.1], [0.2, 0.1]

    def row(env, n, col, scores):
        return {"env": env, "expert_trajs": n, "column": col, "scores": scores, "seeds": list(range(len(scores))),
                "mean": sum(scores) / len(scores), "std": 0.0}
    rows = [row("hopper", 3, "alg2_w", [0.3, 0.3, 0.3]), row("hopper", 3, "bc", [0.6] * 20),
            row("hopper", 1, "alg2_w", [0.45, 0.45, 0.45]), row("walker2d", 1, "bc", [0.5] * 20)]
    md = "\n".join(table1.disagreements(rows, ref))
    hopper = md.split("* **hopper**")[1].split("* **halfcheetah**")[0]
    assert "alg2 w, 3 trajectories: 0.30 ± 0.00, below the paper's 0.80 ± 0.10" in hopper
    assert "bc, 3 trajectories: 0.60" in hopper  # 0.6 >= 0.2 + 0.1 + 0.1: above the paper
    assert "alg2 w vs bc: paper yes, ours no" in hopper and "disagrees" in hopper
    assert "1 trajectories" not in hopper  # 0.45 lies within the paper's 0.5 ± 0.1
    assert "**walker2d**: no cell outside the paper's spread" in md
    assert "diagnose: not run for this cell" in hopper


def test_table2_disagreements_list_modes_outside_the_paper_spread_and_ties(tmp_path, monkeypatch):
    """table2.disagreements: a start mode 0.1 or more outside the paper's mean ± std is listed,
    one within it is not, behaviour tied with another mode where the paper orders them is
    listed, and a task with neither says so."""
    import table2

    monkeypatch.setattr(common, "RESULTS", str(tmp_path))
    monkeypatch.setattr(common, "CELLS", str(tmp_path / "cells"))
    ref = {env: {s: [0.3, 0.05] for s in table2.STARTS} for env in table2.ENVS}
    for env in table2.ENVS:
        ref[env]["behaviour"] = [0.7, 0.1]

    def row(scores):
        return {"scores": scores, "seeds": list(range(len(scores))), "mean": sum(scores) / len(scores), "std": 0.0}
    by = {("hopper", "behaviour"): row([0.7, 0.72, 0.68]), ("hopper", "initial"): row([0.05, 0.05, 0.05]),
          ("hopper", "expert"): row([0.69, 0.71, 0.70]), ("hopper", "arbitrary"): row([0.18, 0.18, 0.18]),
          ("walker2d", "behaviour"): row([0.7, 0.7, 0.7]), ("walker2d", "initial"): row([0.31, 0.29, 0.3])}
    md = "\n".join(table2.disagreements(by, ref, 3))
    hopper = md.split("* **hopper**")[1].split("* **halfcheetah**")[0]
    assert "initial starts: 0.05 ± 0.00, below the paper's 0.30 ± 0.05" in hopper
    assert "expert starts: 0.70 ± 0.00, above the paper's 0.30 ± 0.05" in hopper
    assert "behaviour > expert: paper yes, ours tie" in hopper
    assert "arbitrary starts" not in hopper  # 0.18 lies within 0.3 - 0.05 - 0.1
    assert "behaviour starts" not in hopper and "diagnose: not run for this cell" in hopper
    assert "**walker2d**: no mode outside the paper's spread" in md


def test_horizon_study_runs_the_tuned_lambda_and_shares_table1_s_cell(monkeypatch):
    """horizon.plan: the horizons at the task's tuned lambda (the cells set none, so H = 10 is
    Table 1's 3-trajectory cell), the penalty study at the grid's other lambdas; a task without
    a tuned lambda names the default in every cell."""
    import horizon
    import table1

    monkeypatch.setattr(horizon, "tuned_penalty", lambda env, est="aleatoric": {"penalty_coef": 0.2} if env == "a" else None)
    assert horizon.plan("a") == [("horizon", h, None) for h in horizon.HORIZONS] + [("penalty", 10, 0.0),
                                                                                    ("penalty", 10, 0.05)]
    assert horizon.cell_of("hopper", 10, None).name == table1.cell_of("hopper", 3, "alg2_w").name
    assert "--penalty-coef" not in horizon.cell_of("hopper", 5, None).extra
    assert horizon.cell_of("hopper", 10, 0.05).extra == ("--penalty", "aleatoric", "--penalty-coef", "0.05")
    plan_b = horizon.plan("b")  # no tuned lambda: the default, named
    assert all(c == 0.05 for s, h, c in plan_b if s == "horizon") and ("penalty", 10, 0.05) not in plan_b


def test_run_all_partial_starts_long_groups_and_packs_what_a_later_run_resumes(monkeypatch, tmp_path):
    """``--run --partial``: a group whose estimate outlasts the budget starts anyway; a group
    with a checkpoint counts only its epochs left; a stopped group's directories (its batch
    directory and its cells') are listed, and resume_pack.py archives them with the newest
    checkpoint only and without a finished BC's training state, to unpack under the same root."""
    import argparse
    import json
    import tarfile

    import resume_pack
    import run_all
    import table1

    cells_dir = _results_in(tmp_path, monkeypatch)  # records, stale folder, policies and diagnoses all under tmp
    runs = tmp_path / "runs"
    cells = [table1.cell_of("hopper", n, "advil") for n in (1, 3, 10, 30)]
    batch = common.training_dir(cells, str(runs))
    assert batch == str(runs / "hopper-advil-w-batch-e1-e3-e10-e30-behaviour-h10")
    assert common.training_dir(cells[:1], str(runs)) == str(runs / cells[0].name)
    for step in ("500", "550", "600.orbax-checkpoint-tmp-1"):
        os.makedirs(os.path.join(batch, "checkpoints", step, "default"))
        open(os.path.join(batch, "checkpoints", step, "default", "w"), "w").write(step)
    os.makedirs(os.path.join(batch, "bc_training", "checkpoints", "7"))
    os.makedirs(os.path.join(batch, "bc_policy"))
    open(os.path.join(batch, "bc.trained.json"), "w").write("{}")
    for c in cells:
        os.makedirs(runs / c.name)
        (runs / c.name / "config.json").write_text("{}")
    assert common.epochs_checkpointed(batch) == 550 and common.epochs_checkpointed(str(tmp_path)) == 0
    entries = [e for e in run_all.plan(["table1"], ["hopper"]) if e["cell"].algo == "advil"]
    group = [dict(e, estimate={"s": 1000.0}) for e in entries]
    assert run_all.remaining_estimate(group, str(runs)) == pytest.approx(4000.0 * (1 - 550 / common.PAPER_EPOCHS))
    started = []
    monkeypatch.setattr(run_all, "run_group", lambda cells, *a: started.append([c.name for c in cells]) or 1)
    args = argparse.Namespace(budget_s=10.0, concurrency=1, train_args="", runs_root=str(runs), algos=["advil"])
    out = run_all.run(group, args)
    assert started == [] and out["groups_skipped_for_budget"] and out["groups_stopped"] == []
    out = run_all.run(group, argparse.Namespace(**vars(args), partial=True))
    assert started == [[c.name for c in cells]]
    (stopped,) = out["groups_stopped"]
    assert stopped["epochs_checkpointed"] == 550 and stopped["cells"] == started[0]
    assert sorted(stopped["dirs"]) == sorted([batch, *(str(runs / c.name) for c in cells)])
    plan = tmp_path / "run_all.json"
    plan.write_text(json.dumps({"summary": out}))
    archive = tmp_path / "out" / "run_all.tgz"
    assert resume_pack.main([str(plan), str(runs), str(archive)]) == 0
    names = tarfile.open(archive).getnames()
    name = os.path.basename(batch)
    assert f"{name}/checkpoints/550/default/w" in names and f"{name}/bc_policy" in names
    assert not [n for n in names if "/500" in n or "tmp" in n or "bc_training" in n]
    assert all(f"{c.name}/config.json" in names for c in cells)
    # unpacked under a fresh root, the next run finds the checkpoint and resumes
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    tarfile.open(archive).extractall(fresh)
    assert common.epochs_checkpointed(str(fresh / name)) == 550
    # nothing stopped: nothing written
    plan.write_text(json.dumps({"summary": {"groups_stopped": []}}))
    assert resume_pack.pack(str(plan), str(runs), str(tmp_path / "none.tgz")) == [] and not (tmp_path / "none.tgz").exists()
    plan.write_text(json.dumps({"summary": {"groups_stopped": [{"dirs": [str(tmp_path)]}]}}))
    with pytest.raises(ValueError, match="outside"):
        resume_pack.pack(str(plan), str(runs), str(tmp_path / "x.tgz"))



def test_resume_pack_unfinished_packs_the_stopped_trainer_runs_only(tmp_path):
    """``resume_pack.py --unfinished ROOT OUT``: run directories with checkpoints and no summary
    (advil runs stopped at a budget) go in with their newest checkpoint; a finished run and a
    directory that never checkpointed stay out; nothing to pack writes nothing."""
    import tarfile

    import resume_pack

    root = tmp_path / "advil_rollouts"
    for d, steps, done in (("hopper_r5000", ("300", "350"), False), ("hopper_r1000", ("1000",), True),
                           ("walker2d_r5000", (), False)):
        (root / d).mkdir(parents=True)
        (root / d / "config.json").write_text("{}")
        for st in steps:
            (root / d / "checkpoints" / st).mkdir(parents=True)
            (root / d / "checkpoints" / st / "state").write_text(st)
        if done:
            (root / d / "summary.json").write_text("{}")
    out = tmp_path / "resume" / "advil_rollouts.tgz"
    assert resume_pack.main(["--unfinished", str(root), str(out)]) == 0
    names = tarfile.open(out).getnames()
    assert "hopper_r5000/checkpoints/350/state" in names and "hopper_r5000/config.json" in names
    assert not [n for n in names if "/300" in n or n.startswith(("hopper_r1000", "walker2d_r5000"))]
    (root / "hopper_r5000" / "summary.json").write_text("{}")
    assert resume_pack.pack_unfinished(str(root), str(tmp_path / "none.tgz")) == []
    assert not (tmp_path / "none.tgz").exists()
    assert resume_pack.main(["--unfinished", str(root)]) == 2

def test_run_all_does_not_start_a_group_whose_turn_comes_after_the_budget(launched, tmp_path):
    import time

    import run_all
    import table1

    cells = [table1.cell_of("hopper", n, "advil") for n in (1, 3)]
    assert run_all.run_group(cells, str(tmp_path / "runs"), [], deadline=time.time() + 30) == 1
    assert launched == []
    run_all.run_group(cells, str(tmp_path / "runs"), [], deadline=time.time() + 600)
    assert len(launched) == 1 and launched[0][launched[0].index("-m") + 1] == "mboil_jax.batch"


def test_batch_groups_join_start_modes_at_the_same_counts_into_one_batch(monkeypatch, tmp_path):
    """Table 2's start-state modes (3 trajectories each) run as one batch (modes outer, one run
    directory per cell in that order); Table 1's behaviour cells at other counts stay their own
    batch (its directory keeps its name); other settings never join."""
    import table1
    import table2

    t1 = [table1.cell_of("hopper", n, "alg2_w") for n in (1, 3, 10, 30)]
    t2 = [c for c in table2.cells(["hopper"]) if c.start_states != "behaviour"]
    other = table2.cells(["walker2d"], ["initial"])
    groups = common.batch_groups(t1 + t2 + other)
    assert [[(c.env, c.start_states, c.expert_trajs) for c in g] for g in groups] == [
        [("hopper", "behaviour", n) for n in (1, 3, 10, 30)],
        [("hopper", m, 3) for m in ("initial", "expert", "arbitrary")],
        [("walker2d", "initial", 3)]]
    runs = str(tmp_path)
    assert common.training_dir(groups[0], runs) == os.path.join(runs, "hopper-alg2-w-batch-e1-e3-e10-e30-behaviour-h10")
    assert common.training_dir(groups[1], runs) == os.path.join(runs, "hopper-alg2-w-batch-e3-initial-expert-arbitrary-h10")
    # a grid (two modes at two counts) is one batch; run_all's plan entries group the same way
    grid = [dataclasses_replace(c, start_states=m) for m in ("initial", "expert") for c in t1[:2]]
    entries = [{"cell": c, "status": "missing"} for c in grid]
    assert [[e["cell"] for e in g] for g in common.batch_groups(entries)] == [grid]
    seen = []
    monkeypatch.setattr(common, "run_process", lambda cmd, deadline: seen.append(cmd) or 0)
    monkeypatch.setattr(common, "run_cell", lambda *a, **k: None)
    common.run_batch(groups[1], runs, "paper")
    cmd = seen[0]
    assert cmd[cmd.index("--expert-trajs") + 1:cmd.index("--expert-trajs") + 3] == ["3", "--seeds"]
    i = cmd.index("--start-states")
    assert cmd[i + 1:i + 4] == ["initial", "expert", "arbitrary"]
    i = cmd.index("--run-dirs")
    assert cmd[i + 1:i + 4] == [os.path.join(runs, c.name) for c in groups[1]]
    assert cmd[i + 4:i + 6] == ["--batch-dir", common.training_dir(groups[1], runs)]


def dataclasses_replace(cell, **kw):
    import dataclasses

    return dataclasses.replace(cell, **kw)


def test_start_coverage_reach_is_the_states_within_h_steps_of_each_mode_s_pool():
    """start_coverage.reach: 'initial' is the first H states of every behaviour episode (short
    episodes whole), 'expert' the seed's subset, 'behaviour' a subsample of the behaviour
    states, 'arbitrary' none (its pool is a box)."""
    import numpy as np
    import start_coverage

    from mboil_jax.data.schema import Dataset

    def ds(lengths, d=2, offset=0.0):
        ep = np.concatenate([np.full(n, i) for i, n in enumerate(lengths)])
        obs = np.arange(len(ep) * d, dtype=np.float32).reshape(-1, d) + offset
        z = np.zeros(len(ep), np.float32)
        return Dataset(observations=obs, actions=obs[:, :1], next_observations=obs, rewards=z, terminals=z.astype(bool),
                       timeouts=z.astype(bool), episode=ep)
    beh, sub = ds([5, 2, 4]), ds([3], offset=1000.0)
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(start_coverage.reach("initial", beh, sub, 3, rng), beh.observations[[0, 1, 2, 5, 6, 7, 8, 9]])
    np.testing.assert_array_equal(start_coverage.reach("expert", beh, sub, 3, rng), sub.observations)
    old = start_coverage.POOL_SIZE
    try:
        start_coverage.POOL_SIZE = 4
        b = start_coverage.reach("behaviour", beh, sub, 3, rng)
        assert b.shape == (4, 2) and len({tuple(r) for r in b}) == 4 and all(r in beh.observations for r in b)
    finally:
        start_coverage.POOL_SIZE = old
    assert start_coverage.reach("arbitrary", beh, sub, 3, rng) is None


def test_tuned_penalty_prefers_the_paper_preset_s_choice(tmp_path, monkeypatch):
    """common.tuned_penalty: a lambda tuned at the paper preset (key without a preset) wins over the
    quick preset's; without one the quick choice applies; the termination choice still picks the
    fixed-horizon tuning where it won."""
    import json

    monkeypatch.setattr(common, "RESULTS", str(tmp_path))
    sel = {"lambda": {"hopper/aleatoric/sample/quick": {"choice": 0.0}, "hopper/aleatoric/sample": {"choice": 0.05},
                      "walker2d/aleatoric/sample/quick": {"choice": 0.0},
                      "walker2d/aleatoric/sample/quick/no-terminate": {"choice": 0.5}},
           "termination": {"walker2d/aleatoric/sample/quick": {"choice": "no-terminate"}}}
    (tmp_path / common.PENALTY_SELECTION).write_text(json.dumps(sel))
    assert common.tuned_penalty("hopper") == {"penalty_coef": 0.05, "model_terminate": True, "key": "hopper/aleatoric/sample"}
    w = common.tuned_penalty("walker2d")
    assert w["penalty_coef"] == 0.5 and not w["model_terminate"] and w["key"].endswith("/quick/no-terminate")
    assert common.tuned_penalty("halfcheetah") is None


def test_table_cells_never_print_a_seed_spread_as_none():
    """common.fmt: two decimals, but a std under 0.005 keeps one significant digit (halfcheetah's
    alg2 w at 3 trajectories, 0.433 / 0.439 / 0.442, printed as '± 0.00')."""
    import numpy as np

    from common import fmt

    sc = np.array([0.43253807682399914, 0.4389912302082526, 0.4424093145888132])
    assert fmt(sc.mean(), sc.std()) == "0.44 ± 0.004"
    assert fmt(0.7, 0.11) == "0.70 ± 0.11" and fmt(0.5, 0.0) == "0.50 ± 0.00" and fmt(None, None) == "not run"


def test_penalty_error_reads_each_policys_own_transitions_and_ranks_them_against_the_score(tmp_path, monkeypatch):
    """experiments/penalty_error.py: per lambda and seed, T_l's error on the trained policy's own
    transitions (not BC's), the fraction above the threshold, and Spearman(error, score) across
    policies; a diagnose already present is read, not re-run."""
    import json

    import numpy as np

    import penalty_error
    from horizon import cell_of

    rng = np.random.default_rng(0)
    cells = [(10, 0.0, cell_of("hopper", 10, 0.0)), (10, 0.2, cell_of("hopper", 10, 0.2)), (5, 0.0, cell_of("hopper", 5, None)),
             (10, 0.05, cell_of("hopper", 10, None))]
    monkeypatch.setattr(penalty_error, "study_cells", lambda env: cells)
    recs = {c.name: {"seeds": [0, 1], "scores": [0.3 + lam, 0.2 + lam]} for _, lam, c in cells}
    recs[cells[2][2].name] = None  # a cell of the study not run yet: skipped
    # the tuned cell's record is the lambda-0 cell's own (its re-run at the tuned lambda pending): measured once
    recs[cells[3][2].name] = {**recs[cells[0][2].name], "penalty_coef": 0.0, "record_of": cells[0][2].name}
    recs[cells[0][2].name] = {**recs[cells[0][2].name], "penalty_coef": 0.0}
    monkeypatch.setattr(penalty_error, "recorded", lambda cell: recs[cell.name])
    monkeypatch.setattr(penalty_error, "RESULTS", str(tmp_path / "results"))
    (tmp_path / "results" / "policies").mkdir(parents=True)
    for _, lam, c in cells[:2]:
        pol = tmp_path / "results" / "policies" / f"{c.name}.npz"
        pol.write_bytes(b"policy " + c.name.encode())
        os.utime(pol, (1e9, 1e9))  # exported before the diagnoses below
        for seed in (0, 1):
            d = tmp_path / "runs" / f"{c.name}-s{seed}"
            d.mkdir(parents=True)
            err = np.abs(rng.normal(size=400)) * (0.2 if lam == 0 else 0.05)  # the penalised policy stays where T_l is right
            bc_err = np.abs(rng.normal(size=400)) * 0.1
            (d / "uncertainty.json").write_text(json.dumps({
                "policies": {"bc": {}, "alg2": {}, "random": {}},
                "samples": {"alg2": {"error": err.tolist(), "u": (err * 2 + 0.01 * rng.random(400)).tolist()},
                            "bc": {"error": bc_err.tolist(), "u": bc_err.tolist()}, "random": {"error": [9.0], "u": [9.0]}}}))
            (d / "run.json").write_text('{"command": "python -m mboil_jax.diagnose ...", "wall_s": 1.0}')
    # the diagnoses are newer than the policies, so they are read (a re-run would fail: no mboil_jax.diagnose here)
    real_run = penalty_error.subprocess.run
    monkeypatch.setattr(penalty_error.subprocess, "run", lambda cmd, *a, **k: pytest.fail("re-ran a diagnose")
                        if "mboil_jax.diagnose" in cmd else real_run(cmd, *a, **k))
    out = penalty_error.main(["--env", "hopper", "--seeds", "0", "1", "--runs-root", str(tmp_path / "runs")])
    by = {(r["lambda"], r["seed"]): r for r in out["rows"]}
    assert set(by) == {(0.0, 0), (0.0, 1), (0.2, 0), (0.2, 1)} and {r["horizon"] for r in out["rows"]} == {10}
    assert len(out["rows"]) == 4
    assert by[(0.2, 1)]["score"] == pytest.approx(0.4)
    assert by[(0.0, 0)]["policy"]["error_mean"] > 2 * by[(0.2, 0)]["policy"]["error_mean"]
    assert by[(0.0, 0)]["policy"]["error_above_threshold"] > by[(0.2, 0)]["policy"]["error_above_threshold"]
    assert by[(0.0, 0)]["policy"]["spearman_error_u"] > 0.9 and by[(0.0, 0)]["policy"]["transitions"] == 400
    assert out["spearman_error_vs_score"] < -0.5  # lower error on the policy's transitions, higher score
    md = (tmp_path / "results" / "penalty_error_hopper.md").read_text()
    assert "| 10 | 0.2 | 1 | 0.400 |" in md and "Means over the seeds" in md
    # a policy exported after its diagnose (the cell re-run) is measured again; a recorded sha decides where kept
    d, pol = tmp_path / "runs" / f"{cells[0][2].name}-s0", tmp_path / "results" / "policies" / f"{cells[0][2].name}.npz"
    assert penalty_error.cached_for(str(d), str(pol))
    os.utime(pol, None)
    assert not penalty_error.cached_for(str(d), str(pol))
    from mboil_jax.util.io import file_sha256

    (d / "run.json").write_text(json.dumps({"policy_sha256": file_sha256(str(pol))}))
    assert penalty_error.cached_for(str(d), str(pol))
    pol.write_bytes(b"another policy")
    os.utime(pol, (1e9, 1e9))
    assert not penalty_error.cached_for(str(d), str(pol))


def test_table1_names_the_penalty_study_beside_the_tuned_cell(tmp_path, monkeypatch):
    """table1.penalty_facts: per lambda the mean error on the policy's own transitions, BC's and the
    score from penalty_error_ENV.json, the cell's own lambda marked; None without the file."""
    import json

    import common
    import table1

    monkeypatch.setattr(common, "RESULTS", str(tmp_path))
    assert table1.penalty_facts("hopper", {"penalty_coef": 0.0, "seeds": [0], "scores": [0.4]}) is None
    rows = [{"horizon": 10, "lambda": lam, "seed": s, "score": 0.4 + lam + s / 100, "policy": {"error_mean": 0.08 - lam / 4},
             "bc": {"error_mean": 0.06}} for lam in (0.0, 0.2) for s in (0, 1)]
    rows.append({"horizon": 5, "lambda": 0.0, "seed": 0, "score": 0.9, "policy": {"error_mean": 0.5}, "bc": {"error_mean": 0.5}})
    (tmp_path / "penalty_error_hopper.json").write_text(json.dumps({"rows": rows}))
    rec = {"penalty_coef": 0.0, "seeds": [0, 1], "scores": [0.4, 0.41]}
    txt = table1.penalty_facts("hopper", rec)
    assert "lambda 0 (this cell) 0.080 (BC 0.060, score 0.41)" in txt and "lambda 0.2 0.030 (BC 0.060, score 0.61)" in txt
    assert table1.penalty_facts("hopper", dict(rec, scores=[0.4, 0.5])) is None  # a re-run record: not the policies measured


def test_horizon_table_gives_the_policy_error_only_for_the_records_it_measured(tmp_path, monkeypatch):
    """horizon.policy_error_txt: penalty_error's seed means for the cell, 'not measured' without a
    row or where the measured policies' scores are not the record's (the cell was re-run since)."""
    import json

    import common
    import horizon

    monkeypatch.setattr(common, "RESULTS", str(tmp_path))
    row = {"seeds": [0, 1], "scores": [0.5, 0.7]}
    assert horizon.policy_error_txt("hopper", "c", row) == "not measured"
    rows = [{"cell": "c", "seed": s, "score": sc, "policy": {"error_mean": e}, "bc": {"error_mean": 0.06}}
            for s, sc, e in ((0, 0.5, 0.04), (1, 0.7, 0.02))]
    (tmp_path / "penalty_error_hopper.json").write_text(json.dumps({"rows": rows}))
    assert horizon.policy_error_txt("hopper", "c", row) == "0.030 (0.060), 2 seeds"
    assert horizon.policy_error_txt("hopper", "c", {"seeds": [0, 1], "scores": [0.5, 0.71]}) == "not measured"
    assert horizon.policy_error_txt("hopper", "other", row) == "not measured"


def test_table3_orders_its_columns_per_task_and_lists_the_ties(monkeypatch):
    """table3.orderings / disagreements: each ORDERINGS pair per task from common.ordering_row (the
    paper's order against ours); a tie where the paper orders is listed under its task."""
    import table3

    monkeypatch.setattr(table3, "ENVS", ["hopper"])
    ref = {"hopper": {"bc": (0.14, 0.18), "alg2_expert": (0.68, 0.05), "alg2_w": (0.78, 0.11)}}
    rows = [{"env": "hopper", "column": "bc", "mean": 0.68, "std": 0.05, "scores": [0.6, 0.7, 0.75]},
            {"env": "hopper", "column": "alg2_expert", "mean": 0.68, "std": 0.05, "scores": [0.62, 0.7, 0.72]},
            {"env": "hopper", "column": "alg2_w", "mean": 0.9, "std": 0.01, "scores": [0.89, 0.9, 0.91]}]
    md = "\n".join(table3.orderings(rows, ref))
    assert "| alg2 w > alg2 expert | alg2 expert > bc | alg2 w > bc |" in md
    line = next(x for x in md.splitlines() if x.startswith("| hopper"))
    assert line.count("agrees") == 2 and "tie (interval covers 0)" in line
    import common

    monkeypatch.setattr(common, "record_facts", lambda cell: [])
    monkeypatch.setattr(common, "diagnose_facts", lambda name: None)
    out = "\n".join(table3.disagreements(rows, ref, 3, 20))
    assert "alg2 expert > bc: paper yes, ours tie" in out and "bc: 0.68 ± 0.05, above the paper's 0.14 ± 0.18" in out


def test_horizon_compares_the_best_length_in_the_papers_range_with_those_outside_it(monkeypatch):
    """horizon.against_the_paper: the best recorded H in 5..15 against each recorded H outside it,
    agrees / disagrees / tie from the seed-bootstrap interval; a task with too few H says so."""
    import horizon

    monkeypatch.setattr(horizon, "ENVS", ["hopper", "walker2d"])
    monkeypatch.setattr(horizon, "tuned_lambda", lambda env, penalty="aleatoric": 0.05)
    mk = lambda h, sc, lam=0.05: {"env": "hopper", "study": "horizon", "horizon": h, "scores": sc,  # noqa: E731
                                  "mean": sum(sc) / len(sc), "penalty_coef": lam}
    rows = [mk(1, [0.05, 0.04, 0.06]), mk(5, [0.7, 0.75, 0.72]), mk(10, [0.4, 0.5, 0.45]), mk(25, [0.9, 0.95, 0.92]),
            {"env": "walker2d", "study": "horizon", "horizon": 10, "scores": [0.3], "mean": 0.3, "penalty_coef": 0.0}]
    out = "\n".join(horizon.against_the_paper(rows))
    assert "at lambda 0.05 (tuned), best in range H = 5 (0.72); H = 5 > H = 1: agrees" in out
    assert "H = 5 > H = 25: disagrees" in out
    assert "**walker2d**: not enough H run at one lambda to compare (recorded: 10)." in out
    # H is compared at one lambda: a better H = 10 at another lambda is not the best of lambda 0.05's
    out = "\n".join(horizon.against_the_paper(rows + [mk(10, [0.99, 0.98, 0.97], 0.0), mk(1, [0.1, 0.1, 0.1], 0.0)]))
    assert "at lambda 0 (not the tuned value), best in range H = 10 (0.98); H = 10 > H = 1: agrees" in out
    assert "at lambda 0.05 (tuned), best in range H = 5 (0.72)" in out


def test_table1_bc_cells_cite_the_bc_studies_of_their_setting(tmp_path, monkeypatch):
    """table1.bc_drift_facts: a bc cell's 'where we disagree' line names what bc_drift.py measured at
    its task, trajectory count and sampled demonstrations (episodes leaving the demonstrations'
    states, action error early and late), and bc_demo_noise.py's DART score at that count; nothing
    for a setting neither measured."""
    import common
    import table1

    monkeypatch.setattr(common, "RESULTS", str(tmp_path))
    err = lambda p50: {"p10": 0, "p50": p50, "p90": 0, "n": 1}  # noqa: E731
    row = {"env": "halfcheetah", "expert_trajs": 10, "expert_demos": "sampled", "seeds": [0, 1, 2, 3],
           "left_support": {"fraction": 1.0, "step_p50": 10.0},
           "action_error": {"demonstrations": err(0.25), "bc_steps_0-10": err(1.3), "bc_steps_200-1000": err(2.64),
                            "bc_steps_50-200": err(2.5)}}
    (tmp_path / "bc_drift.json").write_text(json.dumps([row, {**row, "expert_demos": "deterministic",
                                                             "left_support": {"fraction": 0.5, "step_p50": 3.0}}]))
    (tmp_path / "bc_demo_noise_halfcheetah.json").write_text(json.dumps(
        {"trajs": 10, "noise": 0.1, "rows": [{"mode": "sampled", "scores": [0.0]}, {"mode": "dart", "scores": [0.4, 0.6]}]}))
    words = table1.bc_drift_facts("halfcheetah", 10)
    assert "100% of its episodes leave the demonstrations' states (median step 10)" in words
    assert "0.25 on the demonstrations and 2.64 at its steps 200-1000" in words and "4 seeds" in words
    assert "DART noise 0.1 BC scores 0.50 (2 seeds" in words and "50%" not in words
    assert table1.bc_drift_facts("halfcheetah", 3) is None and table1.bc_drift_facts("hopper", 10) is None


def test_fit_summary_says_when_a_resumed_record_kept_no_fit_record():
    """common.fit_summary: fits with epochs and stop reasons in words; a record resumed from saved
    models whose first process kept no fit record says so instead of printing None."""
    rec = {"algo": "alg2", "device": "cpu", "results": {"alg2": {"model_fits": [
        {"epochs": 10, "stop": "max_epochs", "shared_fit": {"epochs": 166, "stop": "early_stopping"}}]}}}
    assert common.fit_summary(rec) == "shared 166 (early_stopping); fine-tunes 10 (max_epochs)"
    rec["results"]["alg2"]["model_fits"] = [{"holdout_mse_elites": 0.003, "source": "runs/x/models: ..."}]
    assert common.fit_summary(rec).startswith("not recorded (resumed from its saved models")


def test_lambda_change_pairs_each_rerun_cell_with_its_record_before(tmp_path, monkeypatch):
    """lambda_change.py: a Table 1 alg2 cell re-run at another lambda (same seeds, expert and
    behaviour data, epochs) is compared seed by seed with its record at the given git revision,
    with U / U_ref on both sides; a cell not re-run, or re-run with another setting, is skipped;
    the tuning grid's difference for the same change is given per task."""
    import json
    import subprocess

    import lambda_change
    import table1

    repo = tmp_path / "repo"
    cells_dir = repo / "results" / "cells"
    cells_dir.mkdir(parents=True)
    for mod in (common, lambda_change):
        monkeypatch.setattr(mod, "CELLS", str(cells_dir))
        monkeypatch.setattr(mod, "RESULTS", str(repo / "results"))
    (repo / "results" / common.PENALTY_SELECTION).write_text(json.dumps({"lambda": {"hopper/aleatoric/sample": {
        "choice": 0.05, "grid": [{"penalty_coef": 0.0, "final_mean": 0.4}, {"penalty_coef": 0.05, "final_mean": 0.7}]}}}))

    def rec(coef, scores, u, **kw):
        return _record(seeds=[0, 1, 2], horizon=10, penalty="aleatoric", penalty_coef=coef, scores=scores,
                       behaviour_sha256="b", expert_sha256="e", u=u, ref=1.0, commit=kw.pop("commit", "c0ffee1"),
                       command=f"train.py --env hopper --algo alg2 --preset paper --penalty-coef {coef:g}", **kw)

    e1, e10, e30 = (table1.cell_of("hopper", n, "alg2_w") for n in (1, 10, 30))
    write = lambda cell, r: (cells_dir / f"{cell.name}.json").write_text(json.dumps(r))  # noqa: E731
    write(e1, rec(0.0, [0.2, 0.3, 0.4], (1.9, 2.0, 1.8)))
    write(e10, rec(0.0, [0.9, 1.0, 1.0], (1.5, 1.6, 1.7)))
    write(e30, rec(0.0, [0.9, 0.9, 0.9], (1.5, 1.5, 1.5)))
    git = lambda *a: subprocess.run(["git", "-C", str(repo), *a], check=True, capture_output=True, text=True)  # noqa: E731
    git("init", "-q"), git("add", "."), git("-c", "user.email=t@t", "-c", "user.name=t", "commit", "-qm", "before")
    rev = git("rev-parse", "HEAD").stdout.strip()
    write(e1, rec(0.05, [0.5, 0.4, 0.5], (0.9, 1.0, 0.95), commit="beef001"))
    write(e10, rec(0.05, [1.0, 1.0, 1.0], (0.9, 0.9, 0.9), epochs=1000))  # another setting: not paired
    other_fit = rec(0.05, [0.0, 0.0, 0.0], (0.9, 0.9, 0.9))  # paired, but it loaded another shared T_l
    for f in other_fit["results"]["alg2"]["model_fits"]:
        f["shared_fit"] = {"stop": "early_stopping", "epochs": 100, "tag": "b01161c2", "holdout_mse_elites": 0.0467}
    write(e30, other_fit)

    out = lambda_change.main(["--before-rev", rev, "--out", str(tmp_path / "lc")])
    row, row30 = out["rows"]
    assert row["lambda_alone"] and not row30["lambda_alone"] and row30["expert_trajs"] == 30
    # the task's summary is over the rows that differ in lambda alone
    assert out["tasks"]["hopper"]["sizes"] == [1] and out["tasks"]["hopper"]["lambda_alone"]
    assert "hopper 30 trajectories: before" in (tmp_path / "lc.md").read_text()
    assert (row["expert_trajs"], row["lambda_before"], row["lambda_after"]) == (1, 0.0, 0.05)
    assert row["paired_diff"]["per_seed"] == pytest.approx([0.3, 0.1, 0.1]) and row["paired_diff"]["seeds_up"] == 3
    assert row["paired_diff"]["mean"] == pytest.approx(0.5 / 3)
    assert row["u_over_ref_before"] == pytest.approx([1.9, 2.0, 1.8]) and max(row["u_over_ref_after"]) == pytest.approx(1.0)
    assert e10.name in out["skipped"] and out["tasks"]["hopper"]["tuning_diff"] == pytest.approx(0.3)
    md = (tmp_path / "lc.md").read_text()
    assert "| hopper | alg2 w | 1 | 0 -> 0.05 | 0.200 / 0.300 / 0.400 | 0.500 / 0.400 / 0.500 | +0.167" in md
    assert "the tuning grid (seeds 10-12, 3 trajectories, `w` data) said +0.300" in md
    with pytest.raises(SystemExit, match="no Table 1 alg2 cell"):  # only w cells were re-run
        lambda_change.main(["--before-rev", rev, "--behaviours", "n", "--out", str(tmp_path / "lc_n")])
    with pytest.raises(SystemExit, match="not a commit"):
        lambda_change.main(["--before-rev", "no-such-rev", "--out", str(tmp_path / "lc")])


def test_expert_uncertainty_reads_each_cells_per_sample_sets_and_names_the_policy_measured(tmp_path, monkeypatch):
    """expert_uncertainty.py: U's and the true error's median on held-out expert transitions over
    their median on held-out behaviour transitions, the per-step penalty there at the cell's lambda,
    and the trained policy's U ratio labelled with the lambda of the policy the report measured (a
    report of another policy than the cell's file is the replaced policy's); cells without a report
    are left out."""
    import json

    import expert_uncertainty
    import table1

    from mboil_jax.util.io import file_sha256

    cells_dir = _results_in(tmp_path, monkeypatch)
    monkeypatch.setattr(expert_uncertainty, "RESULTS", str(tmp_path))
    (tmp_path / "policies").mkdir()

    def report(u_exp, u_beh, e_exp, e_beh, u_pol, sha=None):
        s = lambda u, e: {"u": {"aleatoric": {"p50": u, "n": 4000, "spearman": 0.8}},  # noqa: E731
                          "error": {"p50": e, "mean": e, "p90": e}}
        return {"default_estimator": "aleatoric", "source": {"policy_sha256": sha} if sha else {},
                "sets": {"expert_heldout": s(u_exp, e_exp), "behaviour_heldout": s(u_beh, e_beh)},
                "policies": {"alg2": s(u_pol, 0.01), "bc": s(2 * u_beh, 0.01)}}

    w3, n3, n30 = table1.cell_of("hopper", 3, "alg2_w"), table1.cell_of("hopper", 3, "alg2_n"), table1.cell_of("hopper", 30, "alg2_n")
    for cell, coef in ((w3, 0.05), (n3, 0.05), (n30, 0.05)):
        (cells_dir / f"{cell.name}.json").write_text(json.dumps(
            _record(behaviour=cell.behaviour, expert_trajs=cell.expert_trajs, penalty="aleatoric", penalty_coef=coef,
                    scores=[0.5, 0.5, 0.5], seeds=[0, 1, 2])))
        (tmp_path / "policies" / f"{cell.name}.npz").write_bytes(cell.name.encode())
    for cell, rep in ((w3, report(0.012, 0.01, 0.006, 0.005, 0.015, sha=file_sha256(str(tmp_path / "policies" / f"{w3.name}.npz")))),
                      (n3, report(0.22, 0.01, 0.08, 0.004, 0.02, sha="another policy"))):
        d = tmp_path / "diagnose" / cell.name
        d.mkdir(parents=True)
        (d / "uncertainty.json").write_text(json.dumps(rep))
    (tmp_path / "lambda_change_n.json").write_text(json.dumps({"rows": [{
        "record_after": n3.name, "lambda_before": 0.0, "lambda_after": 0.05,
        "paired_diff": {"mean": 0.12, "seeds_up": 2, "per_seed": [0.1, 0.2, -0.1]}}]}))

    out = expert_uncertainty.main(["--out", str(tmp_path / "eu")])
    by = {(r["behaviour"], r["expert_trajs"]): r for r in out["rows"]}
    assert set(by) == {("w", 3), ("n", 3)}  # n30 has no report
    w, n = by["w", 3], by["n", 3]
    assert w["u_ratio"] == pytest.approx(1.2) and w["error_ratio"] == pytest.approx(1.2)
    assert n["u_ratio"] == pytest.approx(22.0) and n["error_ratio"] == pytest.approx(20.0)
    assert n["penalty_on_expert_states"] == pytest.approx(0.05 * 22.0)
    assert w["report"] == "cell's policy" and n["report"] == "replaced policy"  # n's sha is not the cell's file
    assert [p["lambda"] for p in w["policies"]] == [0.05] and [p["lambda"] for p in n["policies"]] == [0.0]
    assert n["policies"][0]["u_ratio"] == pytest.approx(2.0) and n["paired_diff"] == pytest.approx(0.12)
    # a cell with the report of its own policy and of the one it replaced lists both
    stale = tmp_path / "cells_stale" / "diagnose" / w3.name
    stale.mkdir(parents=True)
    (stale / "uncertainty.json").write_text(json.dumps(report(0.5, 0.01, 0.2, 0.005, 0.03, sha="old")))
    w = {r["expert_trajs"]: r for r in expert_uncertainty.main(["--out", str(tmp_path / "eu")])["rows"]
         if r["behaviour"] == "w"}[3]
    assert w["u_ratio"] == pytest.approx(1.2)  # the held-out sets come from the first report
    assert [(p["report"], p["u_ratio"]) for p in w["policies"]] == [("cell's policy", pytest.approx(1.5)),
                                                                    ("replaced policy", pytest.approx(3.0))]
    md = (tmp_path / "eu.md").read_text()
    assert ("| hopper | n | 3 | 22.00 | 20.00 | 0.80 | 0.05 | 1.100 | 2.00, 0.0100 / 0.0100 (lambda 0) | 2.00 | "
            "0 -> 0.05: +0.120 (2 / 3 up) |") in md
    # the replaced policy's lambda is its set-aside record's where that record was committed with a
    # policy file of the report's sha; a lambda change whose "after" is not the record in place
    # (its cell came back to the "before" lambda) names no lambda
    import hashlib
    import subprocess

    git = lambda *a: subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *a], cwd=tmp_path,  # noqa: E731
                                    check=True, capture_output=True)
    old_rec = json.dumps(_record(penalty="aleatoric", penalty_coef=0.2, scores=[0.3] * 3, seeds=[0, 1, 2]))
    now_rec = (cells_dir / f"{w3.name}.json").read_text()
    now_pol = (tmp_path / "policies" / f"{w3.name}.npz").read_bytes()
    git("init", "-q")
    (cells_dir / f"{w3.name}.json").write_text(old_rec)
    (tmp_path / "policies" / f"{w3.name}.npz").write_bytes(b"the lambda-0.2 policy")
    git("add", "-A")
    git("commit", "-qm", "lambda 0.2")
    (cells_dir / f"{w3.name}.json").write_text(now_rec)
    (tmp_path / "policies" / f"{w3.name}.npz").write_bytes(now_pol)
    (tmp_path / "cells_stale" / f"{w3.name}.json").write_text(old_rec)
    (stale / "uncertainty.json").write_text(json.dumps(report(
        0.5, 0.01, 0.2, 0.005, 0.03, sha=hashlib.sha256(b"the lambda-0.2 policy").hexdigest())))
    rec_n3 = json.loads((cells_dir / f"{n3.name}.json").read_text())
    (cells_dir / f"{n3.name}.json").write_text(json.dumps({**rec_n3, "penalty_coef": 0.0}))
    by = {(r["behaviour"], r["expert_trajs"]): r for r in expert_uncertainty.main(["--out", str(tmp_path / "eu")])["rows"]}
    assert [(p["report"], p["lambda"]) for p in by["w", 3]["policies"]] == [("cell's policy", 0.05), ("replaced policy", 0.2)]
    assert [p["lambda"] for p in by["n", 3]["policies"]] == [None]


def test_n_cells_take_a_lambda_tuned_on_n_where_one_is_recorded_else_the_w_datas(tmp_path, monkeypatch):
    """A grid run on the n data (tune_alg2 --behaviour n) is recorded under its own key
    (select_penalty.tune_key: <env>/<estimator>/<model step>/n); common.tuned_penalty gives it to
    the task's n cells and keeps the w data's choice for the w and expert-only cells; a task with
    no n grid gives its n cells the w data's choice; run_all marks an n record stale only against
    n's own choice."""
    import json

    import run_all
    import select_penalty
    import table1

    cfg = {"env": "hopper", "penalty": "aleatoric", "model_step": "sample", "preset": "paper"}
    assert select_penalty.tune_key({"config": {**cfg, "behaviour": "n"}}) == "hopper/aleatoric/sample/n"
    assert select_penalty.tune_key({"config": cfg}) == "hopper/aleatoric/sample"  # records before the field: w
    _results_in(tmp_path, monkeypatch)
    sel = {"lambda": {"hopper/aleatoric/sample": {"choice": 0.05}, "hopper/aleatoric/sample/n": {"choice": 0.01},
                      "walker2d/aleatoric/sample": {"choice": 0.2}}}
    (tmp_path / common.PENALTY_SELECTION).write_text(json.dumps(sel))
    assert common.tuned_penalty("hopper", behaviour="n")["key"] == "hopper/aleatoric/sample/n"
    assert common.tuned_penalty("hopper")["penalty_coef"] == 0.05
    assert common.tuned_penalty("hopper", behaviour="none")["penalty_coef"] == 0.05  # alg2 expert: w's choice
    assert common.tuned_penalty("walker2d", behaviour="n")["penalty_coef"] == 0.2  # no n grid: w's
    n3, w3 = table1.cell_of("hopper", 3, "alg2_n"), table1.cell_of("hopper", 3, "alg2_w")
    assert common.penalty_args(n3) == ["--penalty-coef", "0.01"] and common.penalty_args(w3) == ["--penalty-coef", "0.05"]
    assert common.cell_lambda(n3)[1] == 0.01
    # the mark of an n cell on w's lambda: walker2d's (no n grid), not hopper's, never a w cell's
    assert common.lambda_borrowed(table1.cell_of("walker2d", 3, "alg2_n")) and not common.lambda_borrowed(n3)
    assert not common.lambda_borrowed(table1.cell_of("walker2d", 3, "alg2_w"))
    at_w_choice = _record(behaviour="n", penalty="aleatoric", penalty_coef=0.05)
    assert run_all.TUNED_LAMBDA in run_all.stale_reasons(at_w_choice, n3)
    assert run_all.TUNED_LAMBDA not in run_all.stale_reasons(_record(behaviour="n", penalty="aleatoric", penalty_coef=0.01), n3)
    assert run_all.TUNED_LAMBDA not in run_all.stale_reasons(_record(penalty="aleatoric", penalty_coef=0.05), w3)
