"""Shared pieces of the experiment scripts: run a cell (skipping finished ones),
aggregate ``summary.json`` files into result rows, write ``results/<name>.{json,md}``.

A *cell* is one (env, algo, behaviour, expert_trajs, start_states, horizon, ...) setting
with its seeds; it runs as one ``python -m mboil_jax.train`` invocation (seeds vmapped)
in its own run directory, or, with the cells that differ from it only in expert_trajs, as
one ``python -m mboil_jax.batch`` invocation; re-running a script skips every finished
cell.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shlex
import subprocess
import sys

import numpy as np

from mboil_jax.method.variants import VARIANTS
from mboil_jax.run.config import PRESETS, TrainConfig
from mboil_jax.run.evaluate import D4RL_REF, normalise

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results")
RUNS = os.path.join(os.path.dirname(HERE), "runs")
"""run directories of the experiment cells (git-ignored), one folder per script"""
CELLS = os.path.join(RESULTS, "cells")
"""the committed ``summary.json`` of every finished cell, ``<cell name>.json``: the record
a table is built from (runs made elsewhere, e.g. on a GPU host, are copied here)"""
ROW_KEYS = ("env", "algo", "behaviour", "expert_trajs", "start_states", "horizon", "penalty", "penalty_coef",
            "penalty_scale", "rollouts", "epochs", "seeds",
            "scores", "mean", "std", "command", "commit", "device", "wall_s", "expert_sha256", "behaviour_sha256",
            "expert_data")


def paper_reference() -> dict:
    with open(os.path.join(HERE, "paper_reference.json")) as f:
        return json.load(f)


@dataclasses.dataclass(frozen=True)
class Cell:
    env: str
    algo: str
    behaviour: str
    expert_trajs: int
    seeds: tuple[int, ...]
    start_states: str = "behaviour"
    horizon: int = 10
    extra: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        tag = f"{self.env}-{self.algo}-{self.behaviour}-e{self.expert_trajs}-{self.start_states}-h{self.horizon}"
        return tag + ("-" + "-".join(a.strip("-") for a in self.extra) if self.extra else "")

    def argv(self, runs_root: str, preset: str) -> list[str]:
        return ["--env", self.env, "--algo", self.algo, "--behaviour", self.behaviour,
                "--expert-trajs", str(self.expert_trajs), "--seeds", *map(str, self.seeds),
                "--start-states", self.start_states, "--horizon", str(self.horizon), "--preset", preset,
                "--run-dir", os.path.join(runs_root, self.name), "--no-progress", *self.extra]


def load_record(path: str) -> dict | None:
    """The JSON record at ``path``, or None where there is none."""
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return json.load(f)


def record_path(cell: Cell, tag: str = "") -> str:
    """Where the cell's record goes: ``results/cells/<cell>.json``, or, for an ablation run with
    ``tag`` (some flags changed against the cell's protocol), ``results/cells_ablation/<cell>--<tag>.json``."""
    if tag:
        return os.path.join(RESULTS, ABLATION_FOLDER, f"{cell.name}--{tag}.json")
    return os.path.join(CELLS, f"{cell.name}.json")


def recorded(cell: Cell, tag: str = "") -> dict | None:
    """The cell's record: its own (``record_path``), unless that ran another lambda than the one
    the cell runs with now (``cell_lambda``) and another cell's record ran exactly this cell's
    setting (``same_run_record``: e.g. the horizon study's penalty cell at lambda c and Table 1's
    cell once its task's tuned lambda becomes c are one run). Such a record carries
    ``record_of``: the cell it was recorded as, whose name its policy and diagnose files carry."""
    rec = load_record(record_path(cell, tag))
    if tag or not penalised(cell.algo):
        return rec
    want = cell_lambda(cell)
    got = record_lambda(rec) if rec is not None else None
    if want is None or (got is not None and same_lambda(got, want)):
        return rec
    other = same_run_record(cell, want)
    return rec if other is None else other


def record_name(cell: Cell) -> str:
    """The name the cell's record was recorded as (``recorded``): its policy file and diagnose
    folder carry it."""
    return (recorded(cell) or {}).get("record_of", cell.name)


SAME_RUN_FLAGS = frozenset(("--env", "--algo", "--behaviour", "--seeds", "--start-states", "--horizon", "--preset",
                            "--no-progress", "--penalty", "--penalty-coef", "--resume", "--no-model-terminate",
                            "--model-terminate"))
"""the flags a record's command may carry (beside ``PATH_FLAGS``) for it to stand for another
cell's run (``same_run_record``): the cell's own settings and the penalty's"""


def cell_lambda(cell: Cell) -> tuple[str, float, bool] | None:
    """(estimator, lambda, model-rollout termination) a penalised cell runs with: its own
    ``--penalty`` / ``--penalty-coef`` flags, else its task's tuned choice (``tuned_penalty``);
    None where neither gives lambda."""
    extra = list(cell.extra)
    flag = lambda f: extra[extra.index(f) + 1] if f in extra else None  # noqa: E731
    estimator = flag("--penalty") or "aleatoric"
    given = ("--no-model-terminate" not in extra) if any(a.endswith("model-terminate") for a in extra) else None
    if flag("--penalty-coef") is not None:  # penalty_args adds nothing to such a cell
        return estimator, float(flag("--penalty-coef")), True if given is None else given
    tuned = tuned_penalty(cell.env, estimator, behaviour=cell.behaviour)
    if tuned is None:
        return None
    return estimator, tuned["penalty_coef"], tuned["model_terminate"] if given is None else given


def record_lambda(rec: dict) -> tuple[str, float, bool] | None:
    """(estimator, lambda, model-rollout termination) a record ran with (``cell_lambda``'s form)."""
    if rec.get("penalty_coef") is None:
        return None
    return rec.get("penalty") or "aleatoric", float(rec["penalty_coef"]), bool(rec.get("model_terminate", True))


def same_lambda(a: tuple[str, float, bool], b: tuple[str, float, bool]) -> bool:
    """Whether two (estimator, lambda, termination) settings (``cell_lambda``) give the same lambda
    and model-rollout termination (the estimator is compared where it matters, ``same_run_record``)."""
    return abs(a[1] - b[1]) <= 1e-9 and a[2] == b[2]


def same_run_record(cell: Cell, want: tuple[str, float, bool]) -> dict | None:
    """Another cell's current record in ``results/cells/`` that ran ``cell``'s setting at lambda
    ``want``: the same task, algorithm, data, expert trajectories, seeds, start states, horizon,
    preset, default rollouts and model step, a command with no flag outside ``SAME_RUN_FLAGS``,
    and nothing stale about it under today's protocol (``run_all.STALE_CHECKS``). None where there
    is none, or where ``cell`` sets flags of its own beyond the penalty's."""
    import glob

    from run_all import STALE_CHECKS

    if any(a.startswith("--") and a not in SAME_RUN_FLAGS for a in cell.extra):
        return None
    for path in sorted(glob.glob(os.path.join(CELLS, "*.json"))):
        name = os.path.basename(path)[:-5]
        if name == cell.name:
            continue
        rec = load_record(path)
        if not (rec.get("env") == cell.env and rec.get("algo") == cell.algo and rec.get("behaviour") == cell.behaviour
                and rec.get("expert_trajs") == cell.expert_trajs and tuple(rec.get("seeds") or ()) == cell.seeds
                and rec.get("start_states") == cell.start_states and rec.get("horizon") == cell.horizon):
            continue
        lam = record_lambda(rec)
        if lam is None or lam[0] != want[0] or not same_lambda(lam, want):
            continue
        flags = command_flags(rec.get("command") or "")
        if (set(flags) - SAME_RUN_FLAGS or flags.get("--preset") != ("paper",) or rollouts_of(rec) != DEFAULT_ROLLOUTS
                or (rec.get("model_step") or "sample") != "sample" or any(check(rec) for check in STALE_CHECKS.values())):
            continue
        return {**rec, "record_of": name}
    return None


def is_done(cell: Cell, runs_root: str) -> bool:
    return recorded(cell) is not None or os.path.exists(os.path.join(runs_root, cell.name, "summary.json"))


def run_process(cmd: list[str], deadline: float | None = None) -> int:
    """Runs ``cmd``; at ``deadline`` (a ``time.time()`` value) sends it SIGINT (the trainer
    stops after its current chunk, whose checkpoint ``--resume`` continues from) and kills
    it 120 s later. Returns its exit status."""
    import signal
    import time

    p = subprocess.Popen(cmd, start_new_session=deadline is not None)
    if deadline is None:
        return p.wait()
    try:
        return p.wait(timeout=max(1.0, deadline - time.time()))
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGINT)
        try:
            return p.wait(timeout=120)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            return p.wait()


PENALTY_SELECTION = "penalty_selection.json"
"""results/penalty_selection.json: the estimator and, per task, lambda and the model-rollout
termination chosen by ``select_penalty.py`` on tuning seeds (the one procedure every task's
lambda comes from)"""


OWN_LAMBDA_BEHAVIOURS = ("n", "mix")
"""behaviour datasets whose cells take a lambda tuned on their own data where one is recorded
(key ``<env>/<estimator>/<model step>/<behaviour>``), else the ``w`` data's: on ``n`` T_l's U on
the expert's states is 2-92 times its on-data value (hopper 8-92; 1.1-3 on ``w``;
results/expert_uncertainty.md), so a lambda chosen on ``w`` prices the expert's states differently there"""


def choice_bases(env: str, estimator: str, model_step: str, behaviour: str | None) -> tuple[list[str], list[str]]:
    """The penalty_selection.json keys (before any ``/no-terminate``) a cell's lambda may come
    from, in order of preference: those tuned on the cell's own data (``OWN_LAMBDA_BEHAVIOURS``;
    none for ``w``), then the ``w`` data's; each at the paper preset, then the quick preset."""
    first = f"{env}/{estimator}/{model_step}"
    own = [f"{first}/{behaviour}", f"{first}/{behaviour}/quick"] if behaviour in OWN_LAMBDA_BEHAVIOURS else []
    return own, [first, f"{first}/quick"]


def tuned_penalty(env: str, estimator: str = "aleatoric", model_step: str = "sample",
                  behaviour: str | None = "w") -> dict | None:
    """The recorded choice for ``env``: {"penalty_coef": lambda, "model_terminate": bool, "key": the
    choice's key in penalty_selection.json}, or None where that task has no recorded choice. A
    choice tuned at the paper preset (the tables' length and fits) is preferred to the quick
    preset's; for a ``behaviour`` of ``OWN_LAMBDA_BEHAVIOURS``, a choice tuned on that data is
    preferred to both (the ``w`` data's applies where it has none). Where the task was tuned both
    with and without its fall rule on model rollouts, the termination choice picks which tuning's
    lambda applies."""
    path = os.path.join(RESULTS, PENALTY_SELECTION)
    if not os.path.exists(path):
        return None
    with open(path) as f:
        sel = json.load(f)
    own, shared = choice_bases(env, estimator, model_step, behaviour)
    for base in (*own, *shared):
        terminate = (sel.get("termination", {}).get(base) or {}).get("choice", "terminate") == "terminate"
        key = base if terminate else base + "/no-terminate"
        rec = sel.get("lambda", {}).get(key)
        if rec is not None:
            return {"penalty_coef": float(rec["choice"]), "model_terminate": terminate, "key": key}
    return None


def lambda_borrowed(cell: Cell) -> bool:
    """Whether the cell's data should have a lambda of its own (``OWN_LAMBDA_BEHAVIOURS``) and its
    task's choice is the ``w`` data's because none is recorded for that data."""
    own, _ = choice_bases(cell.env, "aleatoric", "sample", cell.behaviour)
    if not own:
        return False
    tuned = tuned_penalty(cell.env, behaviour=cell.behaviour)
    return tuned is not None and not any(tuned["key"] == b or tuned["key"].startswith(b + "/") for b in own)


def penalty_args(cell: Cell, given: list[str] | tuple[str, ...] = ()) -> list[str]:
    """The flags that give a penalised cell its task's tuned lambda (and termination choice), unless
    the cell itself or the ``given`` flags set them (e.g. the horizon study's own lambda); [] for
    algorithms without the penalty or tasks without a recorded choice."""
    if not penalised(cell.algo) or "--penalty-coef" in (*cell.extra, *given):
        return []
    tuned = tuned_penalty(cell.env, behaviour=cell.behaviour)
    if tuned is None:
        return []
    out = ["--penalty-coef", f"{tuned['penalty_coef']:g}"]
    if not tuned["model_terminate"] and not any(a.endswith("model-terminate") for a in (*cell.extra, *given)):
        out.append("--no-model-terminate")
    return out


def run_cell(cell: Cell, runs_root: str, preset: str, run_missing: bool = True, train_args: list[str] = (),
             deadline: float | None = None, tag: str = "") -> dict | None:
    """Runs the cell unless it is recorded or its summary exists (resumes an interrupted
    one; with ``run_missing=False`` only reads; stopped at ``deadline``, see
    ``run_process``). Returns the summary and records it at ``record_path(cell, tag)``."""
    rec = recorded(cell, tag)
    if rec is not None:
        return rec
    summary = os.path.join(runs_root, cell.name, "summary.json")
    if not os.path.exists(summary) and not run_missing:
        return None
    if not os.path.exists(summary):
        args = cell.argv(runs_root, preset)
        resume = ["--resume"] if os.path.exists(os.path.join(runs_root, cell.name, "config.json")) else []
        cmd = [sys.executable, "-m", "mboil_jax.train", *args, *penalty_args(cell, train_args), *train_args, *resume]
        print("+", " ".join(shlex.quote(c) for c in cmd), flush=True)
        code = run_process(cmd, deadline)
        if code != 0 or not os.path.exists(summary):
            print(f"cell {cell.name} failed (exit {code})", flush=True)
            return None
    with open(summary) as f:
        out = json.load(f)
    want = cell_lambda(cell) if penalised(cell.algo) and "--penalty-coef" not in train_args else None
    got = record_lambda(out)
    if want is not None and got is not None and not same_lambda(got, want):
        print(f"cell {cell.name}: {summary} ran lambda {got[1]:g} (model termination {got[2]}), the cell runs "
              f"{want[1]:g} ({want[2]}); not recorded: move that run directory away to run the cell", flush=True)
        return None
    from mboil_jax.util.io import atomic_write_json

    path = record_path(cell, tag)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    atomic_write_json(path, out)
    return out


def parser(doc: str, runs: str, envs: list[str], seeds: int = 3, bc_seeds: bool = False):
    """The flags every experiment script shares."""
    import argparse

    ap = argparse.ArgumentParser(description=doc)
    ap.add_argument("--envs", nargs="*", default=envs)
    ap.add_argument("--seeds", type=int, default=seeds)
    if bc_seeds:
        ap.add_argument("--bc-seeds", type=int, default=20)
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--runs-root", default=os.path.join(RUNS, runs))
    ap.add_argument("--plan-only", action="store_true", help="write the table from recorded cells only")
    ap.add_argument("--train-args", default="", help="extra flags for every cell's command, e.g. "
                    "'--model-max-epochs 30' (recorded in the cells' commands, not in their names)")
    return ap


def batch_groups(cells: list) -> list[list]:
    """``cells`` (``Cell``s, or run_all's plan entries: dicts with a ``"cell"``) as they
    run: the ones that differ only in expert_trajs and start_states run as one
    ``mboil_jax.batch`` where they form a grid (every one of its modes at every one of its
    counts: modes with the same counts join), modes outer, counts in the order given; a group of
    one runs alone."""
    cell = lambda x: x["cell"] if isinstance(x, dict) else x  # noqa: E731
    by_key: dict[tuple, list] = {}
    for x in cells:
        c = cell(x)
        by_key.setdefault((c.env, c.algo, c.behaviour, c.seeds, c.horizon, c.extra), []).append(x)
    groups = []
    for xs in by_key.values():
        by_mode: dict[str, list] = {}
        for x in xs:
            by_mode.setdefault(cell(x).start_states, []).append(x)
        by_counts: dict[tuple, list] = {}  # modes at the same counts: one grid
        for ms in by_mode.values():
            by_counts.setdefault(tuple(cell(x).expert_trajs for x in ms), []).append(ms)
        for grids in by_counts.values():
            groups.append([x for ms in grids for x in ms])
    return groups


def execute(cells: list[Cell], args) -> None:
    """Runs the given cells that are not finished yet (nothing with --plan-only). Cells
    that differ only in the number of expert trajectories or the start-state mode run
    together as one ``python -m mboil_jax.batch`` invocation (``batch_groups``: their seeds
    become lanes of one vmapped computation: one compile, one training loop); the others one
    by one."""
    if args.plan_only:
        return
    for group in batch_groups([c for c in cells if not is_done(c, args.runs_root)]):
        if len(group) == 1:
            run_cell(group[0], args.runs_root, args.preset, train_args=train_args(args))
        else:
            run_batch(group, args.runs_root, args.preset, train_args(args))


def train_args(args) -> list[str]:
    """Extra flags for every cell's command (``--train-args``): recorded in each cell's
    command, not in its name."""
    return shlex.split(args.train_args or "")


def training_dir(cells: list[Cell], runs_root: str) -> str:
    """Where a group's training checkpoints live: the cell's run directory, or for cells run as
    one ``mboil_jax.batch`` (``batch_groups``) its ``--batch-dir``."""
    c0 = cells[0]
    if len(cells) == 1:
        return os.path.join(runs_root, c0.name)
    counts, modes = batch_axes(cells)
    name = c0.name.replace(f"-e{c0.expert_trajs}-{c0.start_states}-",
                           "-batch-" + "-".join(f"e{n}" for n in counts) + "-" + "-".join(modes) + "-")
    return os.path.join(runs_root, name)


def batch_axes(cells: list[Cell]) -> tuple[list[int], list[str]]:
    """A batch group's expert-trajectory counts and start-state modes, in their order."""
    return list(dict.fromkeys(c.expert_trajs for c in cells)), list(dict.fromkeys(c.start_states for c in cells))


def epochs_checkpointed(run_dir: str) -> int:
    """The epoch of the newest complete training checkpoint in ``run_dir`` (0 where there is none;
    orbax's half-written ``*.orbax-checkpoint-tmp-*`` folders do not count)."""
    ck = os.path.join(run_dir, "checkpoints")
    steps = [int(d) for d in os.listdir(ck) if d.isdigit()] if os.path.isdir(ck) else []
    return max(steps, default=0)


def run_batch(cells: list[Cell], runs_root: str, preset: str, extra: list[str] = (),
              deadline: float | None = None, tag: str = "") -> None:
    """One ``mboil_jax.batch`` invocation for a ``batch_groups`` group (cells that differ only
    in expert_trajs and start_states; resumed if its batch directory exists; stopped at
    ``deadline``, see ``run_process``); records every finished cell (at ``record_path(cell, tag)``)."""
    c0 = cells[0]
    batch_dir = training_dir(cells, runs_root)
    args = c0.argv(runs_root, preset)
    counts, modes = batch_axes(cells)
    i = args.index("--expert-trajs")
    args[i:i + 2] = ["--expert-trajs", *map(str, counts)]
    i = args.index("--start-states")
    args[i:i + 2] = ["--start-states", *modes]
    i = args.index("--run-dir")
    args[i:i + 2] = ["--run-dirs", *(os.path.join(runs_root, c.name) for c in cells), "--batch-dir", batch_dir]
    started = [os.path.join(batch_dir, "batch.json")] + [os.path.join(runs_root, c.name, "config.json") for c in cells]
    resume = ["--resume"] if any(os.path.exists(p) for p in started) else []
    cmd = [sys.executable, "-m", "mboil_jax.batch", *args, *penalty_args(c0, extra), *extra, *resume]
    print("+", " ".join(shlex.quote(c) for c in cmd), flush=True)
    code = run_process(cmd, deadline)
    for c in cells:
        if run_cell(c, runs_root, preset, run_missing=False, tag=tag) is None:
            print(f"cell {c.name} failed (batch exit {code})", flush=True)


def cell_result(cell: Cell, args, wanted: bool) -> tuple[dict, bool]:
    """(result row, finished?) of a cell from its record (``execute`` runs cells); an
    unfinished cell's row says why it has no numbers."""
    summary = run_cell(cell, args.runs_root, args.preset, run_missing=False)
    if summary:
        r = row(summary)
        want, got = (cell_lambda(cell), record_lambda(summary)) if penalised(cell.algo) else (None, None)
        if want is not None and got is not None and "--penalty-coef" not in cell.extra and not same_lambda(got, want):
            r["lambda_tuned_now"] = want[1]  # a record of the task's earlier choice (OTHER_LAMBDA_MARK)
        if want is not None and "--penalty-coef" not in cell.extra and lambda_borrowed(cell):
            r["lambda_borrowed"] = True  # the w data's choice (BORROWED_LAMBDA_MARK)
        return r, True
    return not_run(cell, "failed" if wanted and not args.plan_only else "not selected in this invocation"), False


RAW_PENALTY_MARK = "†"
"""marks a model-based cell run with the raw penalty lambda * U (``--penalty-scale none``,
or a record from before that flag existed, when the raw penalty was the only one)"""
FEW_ROLLOUTS_MARK = "‡"
"""marks a cell run with fewer rollouts per epoch than the default (``--rollouts``; Table 1's
advil cells, to fit the GPU time available), so fewer PPO samples per update than the other columns"""
DEFAULT_ROLLOUTS = TrainConfig.rollouts
SHORT_MARK = "§"
"""marks a policy-training cell run for fewer epochs than the paper preset's (Table 1's records
before 2026-12-17 ran 1000; experiments/results/training_length.md)"""
PAPER_EPOCHS = PRESETS["paper"]["epochs"]
OTHER_LAMBDA_MARK = "‖"
"""marks a penalised cell whose record ran another lambda than its task's tuned value now (the
paper-preset tuning replaced the quick preset's choice); ``run_all.py`` lists it as stale"""
BORROWED_LAMBDA_MARK = "°"
"""marks a penalised cell on behaviour data of ``OWN_LAMBDA_BEHAVIOURS`` (n) whose task has no
lambda tuned on that data yet, so it ran the ``w`` data's (``lambda_borrowed``)"""
DETERMINISTIC_DEMOS_MARK = "¶"
"""marks a cell whose expert demonstrations are the expert's deterministic mean actions (dataset
kind ``expert_det``), not the default sampled ones the paper's demonstrator recorded"""


def trains_policy(algo: str | None) -> bool:
    """Whether a record's algorithm trains a policy beyond BC (``variants.Variant``)."""
    return getattr(VARIANTS.get(algo), "trains_policy", False)


def penalised(algo: str | None) -> bool:
    """Whether a record's algorithm carries the uncertainty penalty (``variants.Variant``)."""
    return getattr(VARIANTS.get(algo), "penalised", False)


def rollouts_of(rec: dict) -> int:
    """A record's rollouts per epoch: its ``rollouts`` field, or, recorded before summaries named
    it, its command's ``--rollouts`` flag, else the default."""
    if rec.get("rollouts") is not None:
        return int(rec["rollouts"])
    argv = (rec.get("command") or "").split()
    return int(argv[argv.index("--rollouts") + 1]) if "--rollouts" in argv else DEFAULT_ROLLOUTS


def few_rollouts(r: dict) -> bool:
    """Whether a finished row of a policy-training algorithm ran fewer rollouts per epoch
    than the default (marked ``FEW_ROLLOUTS_MARK``)."""
    return r.get("mean") is not None and trains_policy(r.get("algo")) and (r.get("rollouts") or DEFAULT_ROLLOUTS) < DEFAULT_ROLLOUTS


def deterministic_demos(rec: dict) -> bool:
    """Whether a record's (or finished row's) expert demonstrations were the deterministic mean
    action (dataset kind ``expert_det``; before 2026-12-16 that was kind ``expert``, file
    ``<env>_expert_<n>_...``); False where the record names no expert file."""
    name = os.path.basename(rec.get("expert_data") or "")
    return bool(name) and "expert-sampled" not in name


def demos_differ(a: dict | None, b: dict | None) -> bool:
    """Whether two finished rows were trained on different kinds of demonstrations (one
    deterministic, one sampled), so that a difference of their means mixes the two."""
    return bool(a and b and a.get("mean") is not None and b.get("mean") is not None
                and deterministic_demos(a) != deterministic_demos(b))


def short_training(r: dict) -> bool:
    """Whether a finished row of a policy-training algorithm ran fewer epochs than the paper
    preset's (marked ``SHORT_MARK``)."""
    return r.get("mean") is not None and trains_policy(r.get("algo")) and r.get("epochs") is not None \
        and r["epochs"] < PAPER_EPOCHS


def row(summary: dict) -> dict:
    r = {k: summary.get(k) for k in ROW_KEYS}
    if r["penalty_scale"] is None and penalised(summary.get("algo")):
        r["penalty_scale"] = "none"  # recorded before --penalty-scale existed: the raw penalty
    r["rollouts"] = rollouts_of(summary)
    main = summary.get("results", {}).get(summary.get("algo"), {})
    if main.get("returns") and summary.get("env") in D4RL_REF:  # records before d4rl_scores: the same formula
        d4 = main.get("d4rl_scores") or normalise(np.asarray(main["returns"]), D4RL_REF[summary["env"]]).tolist()
        r["d4rl"] = seeds_mean_std(d4)
    u = main.get("uncertainty_mean")
    if u is not None:
        r["uncertainty_mean"] = u
    beside = summary.get("results", {}).get("bc", {}).get("scores") if trains_policy(summary.get("algo")) else None
    if beside:
        r["bc_beside"] = seeds_mean_std(beside)
    return r


def not_run(cell: Cell, reason: str) -> dict:
    return {"env": cell.env, "algo": cell.algo, "behaviour": cell.behaviour, "expert_trajs": cell.expert_trajs,
            "start_states": cell.start_states, "horizon": cell.horizon, "seeds": list(cell.seeds), "scores": None,
            "mean": None, "std": None, "command": None, "commit": None, "device": None, "wall_s": None,
            "not_run": reason}


def fmt(mean, std) -> str:
    """``mean ± std`` to two decimals; a spread that would print as 0.00 keeps one significant
    digit (0.004), so a seed spread is never shown as none."""
    if mean is None:
        return "not run"
    return f"{mean:.2f} ± {std:.2f}" if std >= 0.005 or std == 0 else f"{mean:.2f} ± {std:.1g}"


def d4rl_note(r: dict) -> str:
    """`` (D4RL x.xx)``: a finished row's mean on D4RL's scale, or nothing."""
    return f" (D4RL {r['d4rl'][0]:.2f})" if r.get("d4rl") and r.get("mean") is not None else ""


def marks(r: dict) -> str:
    """The row's marks: the raw penalty, fewer rollouts, fewer epochs than the paper preset,
    deterministic demonstrations, a lambda other than the task's tuned value, the w data's lambda
    on data that should have its own."""
    mark = RAW_PENALTY_MARK if r.get("penalty_scale") == "none" and r.get("mean") is not None else ""
    if few_rollouts(r):
        mark += FEW_ROLLOUTS_MARK
    if short_training(r):
        mark += SHORT_MARK
    if r.get("mean") is not None and deterministic_demos(r):
        mark += DETERMINISTIC_DEMOS_MARK
    if r.get("mean") is not None and r.get("lambda_tuned_now") is not None:
        mark += OTHER_LAMBDA_MARK
    if r.get("mean") is not None and r.get("lambda_borrowed"):
        mark += BORROWED_LAMBDA_MARK
    return mark


def fmt_row(r: dict) -> str:
    """A row's mean ± std with its marks, and the same returns on D4RL's scale in brackets
    where recorded."""
    return fmt(r["mean"], r["std"]) + marks(r) + d4rl_note(r)


def ours_vs_paper(r: dict, paper) -> str:
    """Two table cells: our mean ± std (or 'not run'; with its ``marks``) | the paper's [mean, std]."""
    return f"{fmt_row(r)} | {paper[0]:.2f} ± {paper[1]:.2f}"


def write_results(name: str, rows: list[dict], table_md: str, partial: bool) -> None:
    from mboil_jax.util.io import atomic_write_json, atomic_write_text

    os.makedirs(RESULTS, exist_ok=True)
    atomic_write_json(os.path.join(RESULTS, f"{name}.json"), rows)
    head = f"# {name}\n\n" + ("**Partial**: cells marked 'not run' are pending.\n\n" if partial else "")
    if any(r.get("d4rl") for r in rows):
        head += ("Scores: (return - random) / (expert - random) with each record's references (`reference_returns` "
                 "in its summary: since 2026-12-16 the expert reference is the mean return of the expert dataset "
                 "the demonstrations come from, before that the shipped manifest's expert); in brackets the "
                 "same returns on D4RL's scale (`evaluate.D4RL_REF`).\n\n")
    if any(r.get("penalty_scale") == "none" and r.get("mean") is not None for r in rows):
        head += (f"{RAW_PENALTY_MARK}: run with the raw penalty lambda * U in state units (lambda 1.0, aleatoric; "
                 "the default before `--penalty-scale data`), not with the current default 0.05 * U / U_ref.\n\n")
    few = sorted({r["rollouts"] for r in rows if few_rollouts(r)})
    if few:
        head += (f"{FEW_ROLLOUTS_MARK}: run with {', '.join(map(str, few))} rollouts per epoch (`--rollouts`) "
                 f"instead of the default {DEFAULT_ROLLOUTS}, so each epoch's PPO update (same "
                 "passes and minibatch count) sees that many start states' rollouts, not "
                 f"{DEFAULT_ROLLOUTS}.\n\n")
    short = sorted({r["epochs"] for r in rows if short_training(r)})
    if short:
        head += (f"{SHORT_MARK}: trained for {', '.join(map(str, short))} epochs, not the paper preset's "
                 f"{PAPER_EPOCHS} (the evaluation curves still rose at 1000 on halfcheetah and hopper: "
                 "`results/training_length.md`).\n\n")
    if any(r.get("mean") is not None and deterministic_demos(r) for r in rows):
        head += (f"{DETERMINISTIC_DEMOS_MARK}: the demonstrations are the expert's deterministic mean actions (dataset "
                 "kind `expert_det`), not the default sampled actions of the paper's demonstrator "
                 "(`results/bc_demos.md`); a comparison of means between a marked and an unmarked cell mixes the "
                 "two kinds, a paired comparison against the BC trained beside each seed does not.\n\n")
    other = [r for r in rows if r.get("mean") is not None and r.get("lambda_tuned_now") is not None]
    if other:
        now = ", ".join(f"{e} {lam:g}" for e, lam in sorted({(r["env"], r["lambda_tuned_now"]) for r in other}))
        head += (f"{OTHER_LAMBDA_MARK}: run at another lambda than its task's tuned value now ({now}; "
                 "`results/penalty_selection_lambda.md`): a record of the earlier choice, stale until its cell is re-run "
                 "(`run_all.py --plan`).\n\n")
    if any(r.get("mean") is not None and r.get("lambda_borrowed") for r in rows):
        head += (f"{BORROWED_LAMBDA_MARK}: on the `n` data with the lambda tuned on `w` (no grid on `n` recorded yet): "
                 "T_l's U on the expert's states is far above its on-data value there (`results/expert_uncertainty.md`), "
                 "so `w`'s lambda prices them differently; `tune_alg2.py --behaviour n` tunes `n`'s own.\n\n")
    runs = ["", "Runs (seeds, device, commit, wall time, dataset checksums, command):", ""]
    for r in rows:
        if r.get("command"):
            data = ", ".join(f"{k} data {str(r[f'{k}_sha256'])[:8]}" for k in ("behaviour", "expert") if r.get(f"{k}_sha256"))
            runs.append(f"* {r['env']} {r.get('column', r['algo'])} e{r['expert_trajs']} {r['start_states']} H{r['horizon']}: "
                        f"seeds {r['seeds']}, {r['device']}, commit {str(r['commit'])[:12]}, {r['wall_s']} s, "
                        + (f"{data}, " if data else "")
                        + (f"penalty {r['penalty']} lambda {r['penalty_coef']} scale {r['penalty_scale']}, "
                           if r.get("penalty_scale") and penalised(r.get("algo")) else "") +
                        f"`{r['command']}`")
    atomic_write_text(os.path.join(RESULTS, f"{name}.md"), head + table_md + ("\n".join(runs) + "\n" if len(runs) > 3 else ""))


def seeds_mean_std(scores) -> tuple[float, float]:
    s = np.asarray(scores, float)
    return float(s.mean()), float(s.std())


STALE_FOLDER = "cells_stale"
"""where ``run_all.py --run`` moves a record that is stale under today's protocol before re-running
its cell (``reasons.json`` there says why, per cell)"""


def stale_cells(cells) -> list[str]:
    """``superseded_cells`` lines for those of ``cells`` whose stale record was set aside."""
    return superseded_cells(STALE_FOLDER, "stale under today's protocol, reasons per cell in "
                            f"`results/{STALE_FOLDER}/reasons.json`", {c.name for c in cells})


def superseded_cells(folder: str, why: str, names=None) -> list[str]:
    """Markdown lines for the records in ``results/<folder>/`` (only the cells named in
    ``names``, if given): cells whose run had a fault found later (``why``), kept as
    evidence but out of the table; such a cell is re-run."""
    import glob

    paths = sorted(p for p in glob.glob(os.path.join(RESULTS, folder, "*.json"))
                   if os.path.basename(p) != "reasons.json" and (names is None or os.path.basename(p)[:-5] in names))
    if not paths:
        return []
    out = ["", f"Superseded ({why}; records in `results/{folder}/`, see experiments/README.md): "
           "the cell is re-run with the current default.", "",
           "| cell | seeds | score | bc beside it | device | commit |", "|---|---|---|---|---|---|"]
    for p in paths:
        with open(p) as f:
            s = json.load(f)
        bc = s.get("results", {}).get("bc", {}).get("scores")
        bc_txt = "" if not bc else f"{sum(bc) / len(bc):.2f}"
        out.append(f"| {os.path.basename(p)[:-5]} | {s['seeds']} | {s['mean']:.3f} ± {s['std']:.3f} | {bc_txt} | "
                   f"{s['device']} | {str(s['commit'])[:12]} |")
    return out


U_CONSTANT_REL = 0.01
"""an alg2 record's penalty is constant when every lane's mean U along the rollouts is within
this fraction of its U_ref (the uncertainty issue's acceptance)"""

COLLAPSED_U_FOLDER = "cells_collapsed_u"
"""where a cell's record run before the fixed log-variance bounds goes when the cell is re-run"""


def u_over_ref(rec: dict) -> list[float] | None:
    """Per lane, the record's mean U along the training rollouts over its U_ref (U's mean on
    that lane model's training data); None where the record lacks either."""
    res = rec.get("results", {}).get(rec.get("algo"), {})
    u, fits = res.get("uncertainty_mean"), res.get("model_fits") or []
    refs = [f.get("penalty_ref") for f in fits]
    if not u or len(refs) != len(u) or any(not r for r in refs):
        return None
    return [float(a) / float(b) for a, b in zip(u, refs)]


def constant_penalty(rec: dict) -> bool:
    """Whether the record's mean U along the rollouts equals U_ref to ``U_CONSTANT_REL`` in every lane."""
    ratio = u_over_ref(rec)
    return ratio is not None and all(abs(x - 1.0) <= U_CONSTANT_REL for x in ratio)


def fit_summary(rec: dict) -> str:
    """The record's dynamics fits in words: shared fit and fine-tunes, epochs (stop reason), and
    the epochs run on another machine than the record's (a fit resumed from a copied snapshot
    or loaded from a copied cache: its ``fit_segments``)."""
    fits = rec.get("results", {}).get(rec.get("algo"), {}).get("model_fits") or []
    if fits and all(f.get("epochs") is None and not f.get("shared_fit") for f in fits):
        return "not recorded (resumed from its saved models; the first process kept no fit record)"

    def key(f):
        away = tuple((g["epochs"][0], g["epochs"][1], g.get("device")) for g in f.get("fit_segments") or []
                     if g.get("device") != rec.get("device"))
        return f.get("epochs"), f.get("stop"), away
    shared = sorted({key(f["shared_fit"]) for f in fits if f.get("shared_fit")}, key=str)
    own = sorted({key(f) for f in fits}, key=str)

    def elsewhere(away):  # "; epochs a-b on <machine>" per segment run elsewhere
        return "".join(f"; epochs {a}-{b} on {'a machine not recorded' if d == 'not recorded' else d}"
                       for a, b, d in away)

    def say(fs):
        return ", ".join(f"{e} ({s}{elsewhere(away)})" for e, s, away in fs)
    return (f"shared {say(shared)}; fine-tunes {say(own)}" if shared else say(own)) if fits else "-"


def pairs_with(a: dict, b: dict) -> bool:
    """Whether two records ran the same seeds on the same expert data (so each seed had the same
    expert subset) and can be compared seed by seed."""
    return a.get("seeds") == b.get("seeds") and a.get("expert_sha256") == b.get("expert_sha256")


def paired_record(name: str, like: dict) -> tuple[dict | None, bool]:
    """The cell's record that pairs with ``like`` (``pairs_with``): its current one in
    ``results/cells/`` or, once that was itself replaced, the one in ``results/cells_stale/``;
    the current one where neither pairs; None where the cell has neither. With it, whether
    the record returned is the current one."""
    found = [(r, current) for r, current in ((load_record(os.path.join(CELLS, f"{name}.json")), True),
                                             (load_record(os.path.join(RESULTS, STALE_FOLDER, f"{name}.json")), False))
             if r is not None]
    return next((f for f in found if pairs_with(f[0], like)), found[0] if found else (None, False))


def before_after_penalty_fix(names) -> tuple[list[dict], list[str]]:
    """Each of the cells ``names`` run before the fixed log-variance bounds beside its re-run:
    the old record from ``results/cells_collapsed_u/`` (set aside when the cell was re-run) and
    its re-run (``paired_record``: the record of the same seeds and expert data in ``cells/`` or,
    replaced since, ``cells_stale/``), or, not re-run yet, the record still in ``cells/`` whose
    penalty is constant. Per side: score, U / U_ref per lane, the penalty, the fits; and the
    re-run minus the old run per seed (paired where the seeds agree) with its 95% seed-bootstrap
    interval. Returns the rows and their markdown lines."""
    rows = []
    for name in sorted(names):
        old = load_record(os.path.join(RESULTS, COLLAPSED_U_FOLDER, f"{name}.json"))
        if old is not None:
            new, new_is_current = paired_record(name, old)
        else:  # a current record with the collapsed penalty: a "before" still to be re-run
            old, new, new_is_current = load_record(os.path.join(CELLS, f"{name}.json")), None, False
            if old is None or not constant_penalty(old):
                continue
        rows.append({"cell": name, "before": _side(old), "after": None if new is None else _side(new),
                     "after_minus_before": None if new is None else _difference(old, new),
                     "after_is_current": new is not None and new_is_current})
    if not rows:
        return rows, []
    md = ["", "Before and after the uncertainty fix (fixed log-variance bounds, records run before it in "
          f"`results/{COLLAPSED_U_FOLDER}/`) beside the re-run that pairs with it (same seeds and expert data; "
          f"marked † where that re-run has since been replaced, in `results/{STALE_FOLDER}/`): score, U / U_ref (mean U along the training rollouts over its mean "
          "on the model's training data, per lane: 1.0000 in every lane is a constant penalty), the penalty, the "
          "model fits; the difference is re-run minus old run, paired by seed (same seeds and expert data: the same "
          "expert subset per seed), with its 95% seed-bootstrap interval.", "",
          "| cell | before: score | U / U_ref | penalty | fits | after: score | U / U_ref | penalty | fits | "
          "after - before |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        b, a, d = r["before"], r["after"], r["after_minus_before"]
        mark = "" if a is None or r["after_is_current"] else "†"
        after = ("not re-run yet | | | " if a is None else
                 f"{a['score']}{mark} | {a['u_over_ref_txt']} | {a['penalty']} | {a['fits']}")
        diff = "" if d is None else f"{d['mean']:+.3f} [{d['lo']:+.3f}, {d['hi']:+.3f}] ({d['kind']})"
        md.append(f"| {r['cell']} | {b['score']} | {b['u_over_ref_txt']} | {b['penalty']} | {b['fits']} | {after} | "
                  f"{diff} |")
    return rows, md


DIAGNOSE_FOLDER = "diagnose"
"""``results/diagnose/<cell>/``: ``python -m mboil_jax.diagnose --run-dir`` on a reported cell's
run (seed index 0; ``gpu_run_all.sh`` RUN_DIAGNOSE): diagnose.json, uncertainty.json,
discriminator.json"""


def record_facts(cell: Cell) -> list[str]:
    """What a cell's record says, in words, for the tables' "where we disagree" lines: seeds,
    epochs, demonstrations and device; why it is stale, if it is; lambda and U / U_ref; its
    model fits; its paired gain over the BC trained beside it (seed-bootstrap 95% interval).
    Empty where the cell has no record."""
    import numpy as np

    from run_all import stale_reasons

    rec = recorded(cell)
    if not rec:
        return []
    demos = "deterministic" if deterministic_demos(rec) else "sampled"
    epochs = f"{rec.get('epochs')} epochs, " if trains_policy(cell.algo) else ""
    facts = [f"{len(rec.get('scores') or [])} seeds, {epochs}{demos} demonstrations, {rec.get('device')}"]
    stale = stale_reasons(rec, cell)
    if stale:
        facts.append("stale under today's protocol (" + ", ".join(stale) + ")")
    ratio = u_over_ref(rec)
    if ratio:
        facts.append(f"lambda {rec.get('penalty_coef')}, U / U_ref {min(ratio):.2f}-{max(ratio):.2f}")
    if trains_policy(cell.algo):
        facts.append("fits " + fit_summary(rec))
        beside = rec.get("results", {}).get("bc", {}).get("scores")
        if beside:
            g = np.asarray(rec["scores"]) - np.asarray(beside)
            _, lo, hi = seed_bootstrap(g)
            facts.append(f"gain over the BC beside it {g.mean():+.2f} [{lo:+.2f}, {hi:+.2f}]")
    return facts


def committed_policy(name: str, record_bytes: bytes) -> bytes | None:
    """The policy file ``results/policies/<name>.npz`` as the repository held it in a commit whose
    ``results/cells/<name>.json`` is ``record_bytes`` (the newest such commit), or None where no
    commit holds both (no repository, a record never committed, a cell without a policy)."""
    def git(*a, text=True):
        return subprocess.run(["git", *a], cwd=RESULTS, capture_output=True, text=text)

    blob = subprocess.run(["git", "hash-object", "--stdin"], cwd=RESULTS, input=record_bytes, capture_output=True)
    log = git("log", "--format=%H", "--", f"cells/{name}.json")
    if blob.returncode or log.returncode:
        return None
    want = blob.stdout.decode().strip()
    for commit in log.stdout.split():
        if git("rev-parse", f"{commit}:./cells/{name}.json").stdout.strip() == want:
            policy = git("show", f"{commit}:./policies/{name}.npz", text=False)
            return policy.stdout if policy.returncode == 0 else None
    return None


def measured_this_policy(report: dict, name: str) -> bool:
    """Whether a diagnose report of an exported policy (``source.policy_sha256``) measured the
    cell's policy file now in ``results/policies/<name>.npz``; a report that names no sha (run
    on a run directory, or before the sha was kept) is taken as the cell's (``run_all.set_aside``
    and ``gpu_unpack.sh`` move a replaced record's diagnose folder away with it)."""
    from mboil_jax.util.io import file_sha256

    sha = (report.get("source") or {}).get("policy_sha256")
    policy = os.path.join(RESULTS, "policies", f"{name}.npz")
    return sha is None or (os.path.exists(policy) and file_sha256(policy) == sha)


def diagnose_facts(name: str) -> str | None:
    """What the cell's diagnose reports measured, in words (None where it has none): T_l's
    one-step and open-loop error along the trained policy's model rollouts; Spearman rho of U
    against the true one-step error and that error on the trained policy's, BC's and held-out
    expert transitions; the discriminator's AUC of held-out expert states against the trained
    policy's and how an episode's mean reward ranks true returns."""
    d = os.path.join(RESULTS, DIAGNOSE_FOLDER, name)
    roll, unc, disc = (load_record(os.path.join(d, f)) for f in ("diagnose.json", "uncertainty.json",
                                                                 "discriminator.json"))
    if unc and not measured_this_policy(unc, name):
        unc = None
    parts = []
    if roll:
        one, loop = roll["one_step_error"], roll["open_loop_error"]
        parts.append(f"T_l's one-step error along the policy's {len(one)}-step rollouts {one[0]:.3f} -> {one[-1]:.3f}, "
                     f"open-loop {loop[-1]:.3f} at the last step")
    if unc:
        pol = unc.get("policies", {})
        trained = next((k for k in pol if k not in ("bc", "random")), None)
        err = lambda k: pol[k]["error"]["mean"]  # noqa: E731
        words = [f"Spearman(U, true error) {unc['acceptance']['spearman']:.2f}"]
        if trained:
            words.append(f"true one-step error on {trained} / bc transitions {err(trained):.3f} / {err('bc'):.3f}")
        sets = unc.get("sets", {})
        if "expert_heldout" in sets:
            words.append(f"on held-out expert transitions {sets['expert_heldout']['error']['mean']:.3f}"
                         + (f" (held-out behaviour transitions {sets['behaviour_heldout']['error']['mean']:.3f})"
                            if "behaviour_heldout" in sets else ""))
        parts.append(", ".join(words))
    if disc:
        groups = disc.get("groups", {})
        trained = next((k for k in groups if k not in ("bc", "random") and "+" not in k
                        and not k.startswith("expert")), None)
        words = [f"episode reward ranks returns with Spearman {disc['spearman_episode_reward_return']:.2f}"]
        if trained:
            words.insert(0, f"discriminator AUC held-out expert vs {trained} states {groups[trained]['auc_expert_vs_group']:.2f}")
        parts.append(", ".join(words))
    return "; ".join(parts) or None


ABLATION_FOLDER = "cells_ablation"
"""records of a Table 1 cell re-run with some flags changed, named ``<cell>--<tag>.json``; each is
set beside the cell's current record and the one it replaced (``COLLAPSED_U_FOLDER``)"""
PATH_FLAGS = ("--run-dir", "--run-dirs", "--batch-dir", "--expert-data", "--behaviour-data", "--expert-trajs")
"""flags whose value names where a run wrote or read, or which lanes it batched: not a setting"""


def command_flags(command: str) -> dict[str, tuple[str, ...]]:
    """A record's command as {flag: values} (a bare flag maps to ()), path flags left out."""
    flags, key = {}, None
    for tok in command.split()[1:]:
        if tok.startswith("--"):
            key = tok
            flags[key] = ()
        elif key is not None:
            flags[key] += (tok,)
    return {k: v for k, v in flags.items() if k not in PATH_FLAGS}


def flag_difference(command: str, reference: str) -> str:
    """The settings in which ``command`` differs from ``reference``, as flags; "none" if none."""
    a, b = command_flags(command), command_flags(reference)
    out = [" ".join((k, *a[k])) for k in a if a[k] != b.get(k)]
    out += [f"no {k}" for k in b if k not in a]
    return " ".join(out) or "none"


def ablations() -> tuple[list[dict], list[str]]:
    """Each record in ``results/cells_ablation/`` beside the record it ablates (``paired_record``:
    the cell's record of the same seeds and expert data, current or since replaced) and the
    record that one replaced: the flags it changed against the ablated one, the three scores, and
    the ablation minus each of the other two per seed (paired where seeds and expert data agree)
    with its 95% seed-bootstrap interval. Returns the rows and their markdown lines."""
    import glob

    rows = []
    for path in sorted(glob.glob(os.path.join(RESULTS, ABLATION_FOLDER, "*--*.json"))):
        name, tag = os.path.basename(path)[:-5].split("--", 1)
        abl = load_record(path)
        cur, _ = paired_record(name, abl)
        old = load_record(os.path.join(RESULTS, COLLAPSED_U_FOLDER, f"{name}.json"))
        if cur is None:
            raise SystemExit(f"{path}: ablates cell {name}, which has no record in {CELLS} or "
                             f"{os.path.join(RESULTS, STALE_FOLDER)}")
        rows.append({"cell": name, "tag": tag, "changed": flag_difference(abl["command"], cur["command"]),
                     "ablation": _side(abl), "ablated": _side(cur), "replaced": None if old is None else _side(old),
                     "minus_ablated": _difference(cur, abl), "minus_replaced": None if old is None else _difference(old, abl)})
    if not rows:
        return rows, []
    md = ["", f"Ablations (records in `results/{ABLATION_FOLDER}/`): a cell re-run with the flags shown changed against "
          "the record it ablates (the cell's record of the same seeds and expert data: its current one, or the one "
          f"since replaced, in `results/{STALE_FOLDER}/`), beside that record and the one it replaced in "
          f"`results/{COLLAPSED_U_FOLDER}/`; differences are the ablation minus each, paired by seed, with 95% "
          "seed-bootstrap intervals.", "",
          "| cell | changed against the ablated record | ablation: score | fits | ablated: score | fits | replaced: score "
          "| fits | ablation - ablated | ablation - replaced |", "|---|---|---|---|---|---|---|---|---|---|"]
    txt = lambda d: "" if d is None else f"{d['mean']:+.3f} [{d['lo']:+.3f}, {d['hi']:+.3f}] ({d['kind']})"  # noqa: E731
    for r in rows:
        a, c, o = r["ablation"], r["ablated"], r["replaced"]
        rep = "- | -" if o is None else f"{o['score']} | {o['fits']}"
        md.append(f"| {r['cell']} ({r['tag']}) | `{r['changed']}` | {a['score']} | {a['fits']} | {c['score']} | "
                  f"{c['fits']} | {rep} | {txt(r['minus_ablated'])} | {txt(r['minus_replaced'])} |")
    return rows, md


def _side(rec: dict) -> dict:
    ratio = u_over_ref(rec)
    scale = rec.get("penalty_scale")
    per = " U / U_ref" if scale == "data" else " U"
    return {"seeds": rec.get("seeds"), "scores": rec.get("scores"), "mean": rec.get("mean"),
            "score": f"{rec['mean']:.3f} ± {rec['std']:.3f} ({len(rec.get('scores') or [])} seeds)",
            "u_over_ref": ratio,
            "u_over_ref_txt": "-" if ratio is None else (f"{min(ratio):.4f}" if max(ratio) - min(ratio) < 5e-5
                                                         else f"{min(ratio):.4f}-{max(ratio):.4f}"),
            "penalty": f"{rec.get('penalty')} {rec.get('penalty_coef')} x{per}", "fits": fit_summary(rec),
            "commit": str(rec.get("commit"))[:12], "device": rec.get("device")}


def _difference(old: dict, new: dict) -> dict:
    """``new`` minus ``old``: per seed where both ran the same seeds on the same expert data
    (each seed then has the same expert subset), else as independent seed sets."""
    a, b = old.get("scores"), new.get("scores")
    if pairs_with(old, new):
        m, lo, hi = seed_bootstrap(np.asarray(b, float) - np.asarray(a, float))
        return {"mean": m, "lo": lo, "hi": hi, "kind": "paired"}
    why = "the seeds differ" if old.get("seeds") != new.get("seeds") else "the expert data differ"
    m, lo, hi = diff_bootstrap(b, a)
    return {"mean": m, "lo": lo, "hi": hi, "kind": f"unpaired: {why}"}


def seed_bootstrap(values, n_boot: int = 10_000, seed: int = 0) -> tuple[float, float, float]:
    """Mean of per-seed ``values`` and its seed-bootstrap 95% interval (paired differences:
    pass ``a - b``)."""
    v = np.asarray(values, float)
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, len(v), size=(n_boot, len(v)))].mean(1)
    return float(v.mean()), float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))



def diff_bootstrap(a, b, n_boot: int = 10_000, seed: int = 0) -> tuple[float, float, float]:
    """mean(a) - mean(b) for independent seed sets and its 95% interval, each set resampled
    over its own seeds."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    rng = np.random.default_rng(seed)
    da = a[rng.integers(0, len(a), size=(n_boot, len(a)))].mean(1)
    db = b[rng.integers(0, len(b), size=(n_boot, len(b)))].mean(1)
    d = da - db
    return float(a.mean() - b.mean()), float(np.quantile(d, 0.025)), float(np.quantile(d, 0.975))


def order_verdict(lo: float, hi: float) -> str:
    """'yes' / 'no' / 'tie' for "first above second" from the 95% interval of their difference."""
    return "yes" if lo > 0 else "no" if hi < 0 else "tie"


def ordering_row(label: str, first: dict | None, second: dict | None, paper_first: float, paper_second: float) -> str:
    """One ordering check: the paper's (from its means) against ours (from the seed-bootstrap
    interval of the difference of the two rows' scores; 'not run' when either is missing),
    prefixed with ``label: `` unless ``label`` is empty."""
    pre = f"{label}: " if label else ""
    paper = "yes" if paper_first > paper_second else "no" if paper_first < paper_second else "equal"
    if not first or not second or first.get("scores") is None or second.get("scores") is None:
        return f"{pre}paper {paper}, ours not run"
    d, lo, hi = diff_bootstrap(first["scores"], second["scores"])
    ours = order_verdict(lo, hi)
    agree = "agrees" if ours == paper or (ours, paper) == ("tie", "equal") else \
        "tie (interval covers 0)" if ours == "tie" else "disagrees"
    return f"{pre}paper {paper}, ours {ours} ({d:+.2f} [{lo:+.2f}, {hi:+.2f}]): {agree}"


def where_we_disagree(subject: str, by_env: dict[str, list[str]], none_line: str) -> list[str]:
    """The tables' "Where we disagree with the paper" section: ``subject`` says what is listed; per
    task its lines (each already with its record's and diagnose's facts), or ``none_line``."""
    out = ["", "## Where we disagree with the paper", "",
           f"Per task: {subject}; each with what its record and its diagnose reports say. The reasons are argued in "
           "experiments/README.md, 'Where our numbers agree or disagree with the paper'.", ""]
    for env, lines in by_env.items():
        if not lines:
            out += [f"* **{env}**: {none_line}", ""]
            continue
        out += [f"* **{env}**", *[f"  * {line}" for line in lines], ""]
    return out


def outside_paper(r: dict | None, paper_mean: float, paper_std: float, margin: float) -> str | None:
    """``"mean ± std, below (above) the paper's m ± s"`` where the row's mean lies ``margin`` or more
    outside the paper's mean ± std; None where it does not or the row has no mean."""
    if not r or r.get("mean") is None or abs(r["mean"] - paper_mean) < max(paper_std, 0.0) + margin:
        return None
    side = "below" if r["mean"] < paper_mean else "above"
    return f"{fmt(r['mean'], r['std'])}, {side} the paper's {paper_mean:.2f} ± {paper_std:.2f}"


def penalty_error_rows(env: str) -> list[dict]:
    """``experiments/penalty_error.py``'s rows for the task (one per cell, lambda, H and seed), [] where
    results/penalty_error_ENV.json does not exist."""
    path = os.path.join(RESULTS, f"penalty_error_{env}.json")
    return load_record(path)["rows"] if os.path.exists(path) else []


def measured_this_record(rows: list[dict], record: dict) -> bool:
    """Whether ``rows`` (penalty_error rows of one cell) measured ``record``'s policies: there are
    some, and each seed's score is the record's (a cell re-run since has other scores)."""
    scores = dict(zip(record.get("seeds") or [], record.get("scores") or []))
    return bool(rows) and all(abs(scores.get(x["seed"], float("nan")) - x["score"]) <= 1e-9 for x in rows)
