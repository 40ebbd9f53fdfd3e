"""Every cell of the paper's Tables 1-3 and the horizon study: what is recorded, what is
stale under today's protocol, what is missing, and an estimate of each missing cell's GPU
time; with ``--run``, runs the missing and stale cells on one GPU within a time budget.

    python experiments/run_all.py --plan [--tables table1 table2] [--envs hopper]
    python experiments/run_all.py --run --budget-s 3000 [--concurrency 3] [--train-args '...'] [--algos bc] [--behaviours w]
    python experiments/run_all.py --run --ablation TAG --train-args '--expert-demos deterministic' --algos alg2 --behaviours w
    python experiments/run_all.py --restore 'walker2d-alg2-n-*'

A record is **stale** when a protocol fix since it ran changes what it measures (the
reasons, ``STALE_CHECKS``): fewer epochs than the paper preset, fewer rollouts than the
default, the raw penalty, demonstrations with the deterministic mean action, a dynamics fit
stopped by its epoch cap instead of early stopping, or an uncertainty penalty that is a
constant along every lane's rollouts; and, for a penalised cell that does not set its own lambda,
a lambda or model-rollout termination other than the task's tuned choice
(``results/penalty_selection.json``, ``select_penalty.py``), which is also what ``--run`` gives
such cells (``common.penalty_args``). A stale record stays in the table (with its marks)
until its cell is re-run; ``--run`` moves it to ``results/cells_stale/`` when the cell's group starts.
A set-aside record whose settings are current again (a tuned lambda that came back to the one it
ran) returns with ``--restore`` (``restore``) instead of re-running its cell.

Estimated GPU seconds (``estimate``): the measured wall time of the most similar recorded
GPU cell (same task and algorithm, else the same algorithm on another task), that record's
batch wall time divided among the cells it ran with, scaled by the epochs and rollouts
ratio for the training part (its true-env evaluations, where the record's ``wall_phases_s``
gives them, by the epochs ratio only) and with the fit part kept; cells with no similar record get
``None`` ("no estimate"). ``--run`` executes the cells grouped as the table scripts group
them (cells that differ only in the trajectory count are one ``mboil_jax.batch``), up to
``--concurrency`` groups at once as separate processes sharing the GPU, starts a group only
while the budget left covers its estimate, and stops (SIGINT, then the checkpoint at the
last finished chunk is what a later ``--run`` resumes from) at the budget's end; with
``--partial`` it starts the groups the budget does not cover too (a cell longer than any one
budget then runs in pieces: ``groups_stopped`` in run_all.json names the directories a later
run needs, and a group's estimate counts only its epochs not yet checkpointed). Every
invocation writes ``results/run_all.{json,md}``: the plan with estimated and measured
seconds per cell, and rebuilds every table from the records (``--plan-only`` of each
script). With ``--ablation TAG`` the selected cells run, current ones included, with the
``--train-args`` flags and each record goes to ``results/cells_ablation/<cell>--TAG.json`` (table1
sets it beside the record it pairs with); nothing is set aside.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import fnmatch
import json
import os
import shlex
import shutil
import subprocess
import sys
import time

import horizon
import table1
import table2
import table3
from mboil_jax.method.variants import VARIANTS
from mboil_jax.run.config import PRESETS
from common import (CELLS, DEFAULT_ROLLOUTS, DIAGNOSE_FOLDER, PAPER_EPOCHS, RESULTS, RUNS, STALE_FOLDER, Cell,
                    committed_policy, constant_penalty, deterministic_demos, batch_groups, epochs_checkpointed,
                    penalised, record_path, recorded, rollouts_of, run_batch, run_cell, trains_policy, training_dir, tuned_penalty)

TABLES = {"table1": table1, "table2": table2, "table3": table3, "horizon": horizon}
STALE = os.path.join(RESULTS, STALE_FOLDER)


# ------------------------------------------------------------------ staleness
def capped_fits(rec: dict) -> bool:
    """Whether any of the record's dynamics fits stopped at an epoch cap below the paper preset's
    budget for that fit: a fine-tune (a fit with a ``shared_fit``) ``model_finetune_epochs``, a
    shared or single fit ``model_max_epochs``. A fit that ran the preset's whole budget followed
    the preset's rule (its fine-tunes are 10 epochs at most); one without ``epochs`` counts as capped."""
    paper = PRESETS["paper"]
    fits = rec.get("results", {}).get(rec.get("algo"), {}).get("model_fits") or []
    budgets = [(f, paper["model_finetune_epochs"] if f.get("shared_fit") else paper["model_max_epochs"]) for f in fits]
    budgets += [(f["shared_fit"], paper["model_max_epochs"]) for f in fits if f.get("shared_fit")]
    return any(f.get("stop") == "max_epochs" and (f.get("epochs") or 0) < budget for f, budget in budgets)


STALE_CHECKS = {
    "fewer epochs than the paper preset": lambda r: trains_policy(r.get("algo")) and (r.get("epochs") or 0) < PAPER_EPOCHS,
    "fewer rollouts than the default": lambda r: trains_policy(r.get("algo")) and rollouts_of(r) < DEFAULT_ROLLOUTS,
    "raw penalty": lambda r: penalised(r.get("algo")) and r.get("penalty_scale") in (None, "none"),
    "deterministic demonstrations": deterministic_demos,
    "model fit capped (no early stopping)": capped_fits,
    "constant uncertainty penalty": lambda r: penalised(r.get("algo")) and constant_penalty(r),
}


TUNED_LAMBDA = "lambda other than the task's tuned value"


def stale_reasons(rec: dict, cell: Cell | None = None) -> list[str]:
    """``STALE_CHECKS`` that hold for the record, and, for a penalised ``cell`` that does not set
    its own lambda (the horizon study's cells do), a lambda other than the one the task's tuning
    chose for the cell's behaviour data (``common.tuned_penalty``, penalty_selection.json)."""
    why = [w for w, check in STALE_CHECKS.items() if check(rec)]
    if cell is not None and penalised(cell.algo) and "--penalty-coef" not in cell.extra:
        tuned = tuned_penalty(cell.env, rec.get("penalty") or "aleatoric", rec.get("model_step") or "sample",
                              behaviour=cell.behaviour)
        if tuned is not None and rec.get("penalty_coef") is not None and (
                abs(float(rec["penalty_coef"]) - tuned["penalty_coef"]) > 1e-9
                or bool(rec.get("model_terminate", True)) != tuned["model_terminate"]):
            why.append(TUNED_LAMBDA)
    return why


# ------------------------------------------------------------------ estimates
def gpu_records() -> list[dict]:
    """The GPU cell records with a wall time: the current ones (``CELLS``), then those set aside
    as stale (``STALE``: their settings are old, their measured time is not; ``estimate`` scales
    it and prefers a current record)."""
    out = []
    for folder, stale in ((CELLS, False), (STALE, True)):
        for name in sorted(os.listdir(folder)) if os.path.isdir(folder) else []:
            if not name.endswith(".json") or name == "reasons.json":
                continue
            with open(os.path.join(folder, name)) as f:
                rec = json.load(f)
            if str(rec.get("device", "")).startswith("gpu") and rec.get("wall_s"):
                out.append({**rec, "_stale": stale})
    return out


def estimate(cell: Cell, refs: list[dict]) -> dict | None:
    """GPU seconds for ``cell`` at the paper preset from the most similar GPU record
    (see the module docstring): ``{"s", "from"}`` or None."""
    similar = [r for r in refs if r.get("algo") == cell.algo and r.get("env") == cell.env] or \
              [r for r in refs if r.get("algo") == cell.algo]
    if not similar:
        return None
    ref = max(similar, key=lambda r: (r.get("start_states") == cell.start_states, r.get("behaviour") == cell.behaviour,
                                      r.get("expert_trajs") == cell.expert_trajs, not r.get("_stale")))
    n_cells = len((ref.get("batch") or {}).get("cells") or [None])
    main = ref.get("results", {}).get(ref.get("algo"), {})
    wall = ref["wall_s"] / n_cells
    train = min(wall, (main.get("train_loop_wall_s") or 0.0) / n_cells)
    # the true-env evaluations after each chunk (wall_phases_s, where recorded) grow with the
    # epochs only; the rest of the loop with epochs x rollouts
    evals = min(train, ((ref.get("wall_phases_s") or {}).get("of_which_chunk_evals") or 0.0) / n_cells)
    epochs_ratio = rollouts_ratio = 1.0
    if trains_policy(cell.algo):
        epochs_ratio = PAPER_EPOCHS / max(ref.get("epochs") or PAPER_EPOCHS, 1)
        rollouts_ratio = DEFAULT_ROLLOUTS / max(rollouts_of(ref), 1)
    scaled = (train - evals) * epochs_ratio * rollouts_ratio + evals * epochs_ratio
    return {"s": round(wall - train + scaled, 1),
            "from": f"{ref['env']}-{ref['algo']}-{ref['behaviour']}-e{ref['expert_trajs']} ({ref['device']})"}


# ------------------------------------------------------------------ the plan
def plan(tables, envs) -> list[dict]:
    """One entry per distinct cell of the selected tables: its tables, status, reasons, estimate."""
    refs = gpu_records()
    entries: dict[str, dict] = {}
    for tname in tables:
        for cell in TABLES[tname].cells(envs=envs):
            e = entries.setdefault(cell.name, {"cell": cell, "tables": []})
            e["tables"].append(tname)
    for e in entries.values():
        rec = recorded(e["cell"])
        if rec is None:
            e.update(status="missing", reasons=[], measured_s=None)
        else:
            why = stale_reasons(rec, e["cell"])
            e.update(status="stale" if why else "current", reasons=why, measured_s=rec.get("wall_s"),
                     device=rec.get("device"))
        e["estimate"] = estimate(e["cell"], refs) if e["status"] != "current" else None
    return list(entries.values())


def write_plan(entries: list[dict], extra: dict | None = None) -> None:
    from mboil_jax.util.io import atomic_write_json, atomic_write_text

    rows = [{"cell": e["cell"].name, "tables": e["tables"], "status": e["status"], "reasons": e["reasons"],
             "estimated_s": (e["estimate"] or {}).get("s"), "estimate_from": (e["estimate"] or {}).get("from"),
             "measured_s": e.get("measured_s"), "device": e.get("device")} for e in entries]
    todo = [r for r in rows if r["status"] != "current"]
    est = [r["estimated_s"] for r in todo if r["estimated_s"] is not None]
    from mboil_jax.util.provenance import git_commit

    summary = {"command": "python experiments/run_all.py " + " ".join(sys.argv[1:]), "commit": git_commit(),
               "cells": len(rows), "current": len(rows) - len(todo), "stale": sum(r["status"] == "stale" for r in rows),
               "missing": sum(r["status"] == "missing" for r in rows), "estimated_s_to_do": round(sum(est), 1),
               "without_estimate": len(todo) - len(est), **(extra or {})}
    atomic_write_json(os.path.join(RESULTS, "run_all.json"), {"summary": summary, "cells": rows})
    md = ["# run_all", "", f"`{summary['command']}` at commit {summary['commit']}.", "", f"{summary['cells']} cells: {summary['current']} current, {summary['stale']} stale, "
          f"{summary['missing']} missing; estimated GPU time for the stale and missing ones "
          f"{summary['estimated_s_to_do'] / 60:.0f} min ({summary['without_estimate']} without an estimate; "
          "cells run as batches share fits and compiles, so the sum overstates a batched run).", "",
          "| cell | tables | status | why stale | estimated s | from | measured s | device |",
          "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['cell']} | {', '.join(r['tables'])} | {r['status']} | {'; '.join(r['reasons'])} | "
                  f"{r['estimated_s'] if r['estimated_s'] is not None else ''} | {r['estimate_from'] or ''} | "
                  f"{r['measured_s'] if r['measured_s'] is not None else ''} | {r['device'] or ''} |")
    atomic_write_text(os.path.join(RESULTS, "run_all.md"), "\n".join(md) + "\n")


# ------------------------------------------------------------------ running
def rehome(name: str, git: bool = False) -> str | None:
    """Where the record ``results/cells/<name>.json``, about to be replaced, is the run of another
    cell of the tables that has no record of its own (``common.recorded``'s ``record_of``: the same
    setting at that cell's lambda), moves it there with its policy file and diagnose folder (``git
    mv`` with ``git``, for tracked files) and returns that cell's name; None where no cell wants it."""
    cells = {c.name: c for t in TABLES.values() for c in t.cells()}
    other = next((c for c in cells.values() if c.name != name and not os.path.exists(record_path(c))
                  and (recorded(c) or {}).get("record_of") == name), None)
    if other is None:
        return None
    for folder, suffix in ((CELLS, ".json"), (os.path.join(RESULTS, "policies"), ".npz"),
                           (os.path.join(RESULTS, DIAGNOSE_FOLDER), "")):
        src, dst = os.path.join(folder, name + suffix), os.path.join(folder, other.name + suffix)
        if not os.path.exists(src) or os.path.exists(dst):
            continue
        moved = git and subprocess.run(["git", "mv", src, dst], cwd=RESULTS, capture_output=True).returncode == 0
        if not moved:
            shutil.move(src, dst)
    return other.name


def set_aside(cell: Cell, reasons: list[str]) -> None:
    """Moves a stale record to ``results/cells_stale/`` (with its reasons and its diagnose folder,
    to ``cells_stale/diagnose/``) so that the cell re-runs, unless it is the run of another cell
    of the tables (``rehome``), where it goes instead."""
    from mboil_jax.util.io import atomic_write_json

    other = rehome(cell.name)
    if other is not None:
        print(f"{cell.name}: its record is {other}'s run at that cell's lambda; moved there", flush=True)
        return
    os.makedirs(STALE, exist_ok=True)
    src = os.path.join(CELLS, f"{cell.name}.json")
    shutil.move(src, os.path.join(STALE, f"{cell.name}.json"))
    diag = os.path.join(RESULTS, DIAGNOSE_FOLDER, cell.name)  # its diagnose measured the old run: it goes too
    if os.path.isdir(diag):
        away = os.path.join(STALE, DIAGNOSE_FOLDER, cell.name)
        shutil.rmtree(away, ignore_errors=True)
        os.makedirs(os.path.dirname(away), exist_ok=True)
        shutil.move(diag, away)
    index = os.path.join(STALE, "reasons.json")
    known = json.load(open(index)) if os.path.exists(index) else {}
    known[cell.name] = reasons
    atomic_write_json(index, known)


def restore(patterns: list[str]) -> list[str]:
    """Puts back into ``results/cells/`` each record set aside in ``results/cells_stale/`` for a
    table cell matching one of ``patterns`` that is current again (no ``stale_reasons`` hold for
    it now: the task's tuned lambda came back to the one it ran, say) where the cell's record in
    its place is stale or missing. That record is set aside in turn (``set_aside``, with its
    reasons); the restored one's diagnose folder comes back with it and its policy file from the
    commit that recorded it (``common.committed_policy``; without one the replaced run's policy file is
    removed, not left beside a record it does not belong to). Returns the restored cells' names."""
    from mboil_jax.util.io import atomic_write, atomic_write_json

    cells = {c.name: c for t in TABLES.values() for c in t.cells()}
    index = os.path.join(STALE, "reasons.json")
    done = []
    for name, cell in sorted(cells.items()):
        old = os.path.join(STALE, f"{name}.json")
        if not any(fnmatch.fnmatch(name, p) for p in patterns) or not os.path.exists(old):
            continue
        with open(old, "rb") as f:
            raw = f.read()
        if stale_reasons(json.loads(raw), cell):
            continue
        cur = record_path(cell)
        if os.path.exists(cur):
            with open(cur) as f:
                why = stale_reasons(json.load(f), cell)
            if not why:
                continue  # the record in place is current too: it stays
        policy = committed_policy(name, raw)
        away_diag = os.path.join(STALE, DIAGNOSE_FOLDER, name)
        keep_diag = None
        if os.path.isdir(away_diag):  # out of the way before set_aside puts the replaced run's there
            keep_diag = os.path.join(STALE, DIAGNOSE_FOLDER, f".{name}.restoring")
            shutil.rmtree(keep_diag, ignore_errors=True)
            os.replace(away_diag, keep_diag)
        os.remove(old)
        if os.path.exists(cur):
            set_aside(cell, why)
        atomic_write(cur, lambda f: f.write(raw))
        pol = os.path.join(RESULTS, "policies", f"{name}.npz")
        if policy is not None:
            atomic_write(pol, lambda f: f.write(policy))
        elif os.path.exists(pol):
            os.remove(pol)
        diag = os.path.join(RESULTS, DIAGNOSE_FOLDER, name)
        if keep_diag is not None and not os.path.exists(diag):
            os.makedirs(os.path.dirname(diag), exist_ok=True)
            os.replace(keep_diag, diag)
        known = json.load(open(index)) if os.path.exists(index) else {}
        if name in known and not os.path.exists(old):
            known.pop(name)
            atomic_write_json(index, known)
        print(f"{name}: its set-aside record ({json.loads(raw).get('commit', '?')[:7]}) is current again; restored"
              + ("" if policy is not None else " (no committed policy file found for it)"), flush=True)
        done.append(name)
    return done


def run_group(group: list[Cell], runs_root: str, train_args: list[str], deadline: float, tag: str = "") -> int:
    """Runs one group as the table scripts do (one train or batch process, ``common``),
    stopped at ``deadline``; records the cells that finished (as ablations ``tag``, if given).
    Returns 0 if all did. A group whose turn comes (``--concurrency``) with less than a minute
    of the budget left is not started."""
    if deadline - time.time() < 60:
        print(f"group {[c.name for c in group]}: not started, {deadline - time.time():.0f} s of the budget left",
              flush=True)
        return 1
    if len(group) == 1:
        run_cell(group[0], runs_root, "paper", train_args=train_args, deadline=deadline, tag=tag)
    else:
        run_batch(group, runs_root, "paper", train_args, deadline=deadline, tag=tag)
    return 0 if all(recorded(c, tag) is not None for c in group) else 1


def run(entries: list[dict], args) -> dict:
    t0 = time.time()
    deadline = t0 + args.budget_s
    tag = getattr(args, "ablation", None) or ""
    # an ablation runs every selected cell (its record goes beside the cell's, not over it)
    todo = [e for e in entries if (e["status"] != "current" if not tag else recorded(e["cell"], tag) is None)
            and (not args.algos or e["cell"].algo in args.algos)
            and (not getattr(args, "behaviours", None) or e["cell"].behaviour in args.behaviours)
            and (not getattr(args, "cells", None) or any(fnmatch.fnmatchcase(e["cell"].name, p) for p in args.cells))]
    groups = batch_groups(todo)
    # a batch's estimate: its most expensive cell plus the others' training parts would be
    # closer; the sum is the conservative figure the budget check uses
    jobs = sorted(groups, key=lambda g: -remaining_estimate(g, args.runs_root))
    train_args = shlex.split(args.train_args or "")
    started, skipped = [], []
    with concurrent.futures.ThreadPoolExecutor(max_workers=args.concurrency) as pool:
        futures = {}
        for g in jobs:
            est = remaining_estimate(g, args.runs_root)
            if time.time() + est / args.concurrency > deadline and not getattr(args, "partial", False):
                skipped.append([e["cell"].name for e in g])
                continue
            cells = [e["cell"] for e in g]
            for e in g:  # only the groups that start lose their stale records from the tables
                if e["status"] == "stale" and not tag:
                    set_aside(e["cell"], e["reasons"])
            futures[pool.submit(run_group, cells, args.runs_root, train_args, deadline, tag)] = cells
            started.append([c.name for c in cells])
        for f in concurrent.futures.as_completed(futures):
            print(f"group {[c.name for c in futures[f]]}: exit {f.result()}", flush=True)
    stopped = [stopped_group(cells, args.runs_root, tag) for cells in futures.values()]
    return {"run_wall_s": round(time.time() - t0, 1), "budget_s": args.budget_s, "groups_started": started,
            "groups_skipped_for_budget": skipped, "groups_stopped": [g for g in stopped if g],
            "train_args": args.train_args, "ablation": tag or None}


def remaining_estimate(group: list[dict], runs_root: str) -> float:
    """The group's estimated GPU seconds (the sum over its cells) times the share of its epochs
    not yet checkpointed in ``runs_root`` (a group stopped earlier resumes from there)."""
    est = sum((e["estimate"] or {}).get("s") or 0 for e in group)
    cells = [e["cell"] for e in group]
    if not trains_policy(cells[0].algo):
        return est
    done = epochs_checkpointed(training_dir(cells, runs_root))
    return est * max(0.0, 1.0 - done / PAPER_EPOCHS)


def stopped_group(cells: list[Cell], runs_root: str, tag: str = "") -> dict | None:
    """A started group that has not recorded all its cells: ``{"cells", "dirs", "epochs_checkpointed"}``
    (``dirs``: its training directory and its cells' run directories, what a later ``--run``
    on another machine needs under the same ``--runs-root`` to resume); None if it finished."""
    if all(recorded(c, tag) is not None for c in cells):
        return None
    train_dir = training_dir(cells, runs_root)
    dirs = sorted({train_dir, *(os.path.join(runs_root, c.name) for c in cells)})
    return {"cells": [c.name for c in cells], "dirs": [d for d in dirs if os.path.isdir(d)],
            "epochs_checkpointed": epochs_checkpointed(train_dir)}


def rebuild_tables(tables) -> None:
    here = os.path.dirname(os.path.abspath(__file__))
    for t in tables:
        subprocess.run([sys.executable, os.path.join(here, f"{t}.py"), "--plan-only"], cwd=here, check=False)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--plan", action="store_true", help="write results/run_all.{json,md}; run nothing")
    mode.add_argument("--run", action="store_true", help="run the stale and missing cells within --budget-s")
    mode.add_argument("--rehome", metavar="CELL", help="move CELL's record (with its policy and diagnose files) "
                      "to the cell whose run it is, where one has no record of its own (a record about to be "
                      "replaced; gpu_unpack.sh); prints that cell's name, or nothing")
    mode.add_argument("--restore", nargs="+", metavar="PATTERN",
                      help="put back the set-aside records (results/cells_stale/) of the cells matching these shell "
                           "patterns that are current again, where the record in their place is stale or missing "
                           "(that one is set aside instead; ``restore``); prints the restored cells")
    ap.add_argument("--git", action="store_true", help="with --rehome: git mv tracked files")
    ap.add_argument("--tables", nargs="*", default=list(TABLES), choices=list(TABLES))
    ap.add_argument("--envs", nargs="*", default=["hopper", "halfcheetah", "walker2d"])
    ap.add_argument("--algos", nargs="*", default=None, choices=sorted(VARIANTS),
                    help="with --run: only these algorithms' cells (e.g. bc, which needs no GPU, on a CPU)")
    ap.add_argument("--behaviours", nargs="*", default=None, choices=["w", "n", "none"],
                    help="with --run: only the cells on these behaviour datasets (alg2 w without alg2 n, say)")
    ap.add_argument("--cells", nargs="*", default=None, metavar="PATTERN",
                    help="with --run: only the cells whose names match one of these shell patterns "
                         "(e.g. 'hopper-alg2-w-e3-*-h10')")
    ap.add_argument("--budget-s", type=float, default=3000.0)
    ap.add_argument("--concurrency", type=int, default=3, help="groups running at once (processes on one GPU)")
    ap.add_argument("--partial", action="store_true",
                    help="with --run: start groups whose estimate the budget does not cover too; they stop at "
                         "the budget's end at their last checkpoint (run_all.json's groups_stopped names their "
                         "directories) and a later --run with those directories resumes them")
    ap.add_argument("--runs-root", default=None, help="run directories (default runs/run_all, or "
                    "runs/run_all-TAG with --ablation)")
    ap.add_argument("--train-args", default="", help="extra flags for every cell's command (recorded in it)")
    ap.add_argument("--ablation", default=None, metavar="TAG",
                    help="with --run and --train-args: run the selected cells, current ones included, with those "
                         "flags and record each as results/cells_ablation/<cell>--TAG.json beside the cell's own "
                         "record (table1 sets it beside the record it pairs with); nothing is set aside")
    args = ap.parse_args(argv)
    if args.ablation is not None:
        import re
        if not args.run or not args.train_args:
            ap.error("--ablation needs --run and the flags it changes (--train-args)")
        if not re.fullmatch(r"[a-z0-9][a-z0-9-]*", args.ablation) or "--" in args.ablation:
            ap.error(f"--ablation {args.ablation!r}: expected a tag of lower-case letters, digits and single hyphens")
    if args.runs_root is None:
        args.runs_root = os.path.join(RUNS, "run_all" + (f"-{args.ablation}" if args.ablation else ""))
    if args.rehome:
        print(rehome(args.rehome, git=args.git) or "")
        return
    if args.restore:
        print(json.dumps({"restored": restore(args.restore)}))
        return
    entries = plan(args.tables, args.envs)
    extra = None
    if args.run:
        extra = run(entries, args)
        entries = plan(args.tables, args.envs)
    write_plan(entries, extra)
    rebuild_tables(args.tables)
    s = json.load(open(os.path.join(RESULTS, "run_all.json")))["summary"]
    print(json.dumps(s))


if __name__ == "__main__":
    main()
