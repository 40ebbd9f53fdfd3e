"""Did the paper-preset lambda carry to Table 1? Each re-run alg2 cell against the record it replaced.

The penalty coefficient lambda is tuned on seeds 10-12 (``select_penalty.py lambda``) and the
Table 1 cells then run at the tuned value on seeds 0-2. When the tuned value changes, the cells are
re-run with everything else equal (same seeds, the same expert subset per seed, the same datasets,
epochs and fits), so the old record and its re-run differ in lambda alone and pair seed by seed.
For every Table 1 alg2 cell whose current record (``common.recorded``) ran another lambda than the
cell's record at git revision ``--before-rev`` and pairs with it, this gives: lambda before and
after, both scores per seed, the paired difference (after minus before) with its seed-bootstrap
95% interval and how many seeds rose, and U / U_ref along the training rollouts per lane on each
side (the penalty's own effect: a larger lambda should keep the policy where U is lower).
Per task: the mean paired difference over its sizes.

    python experiments/lambda_change.py --before-rev e95c96f --behaviours w
    python experiments/lambda_change.py --before-rev 1a30fdd --behaviours n --out experiments/results/lambda_change_n

Writes experiments/results/lambda_change.{json,md} (or ``--out``). Reads records only: no training.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))

from common import CELLS, PENALTY_SELECTION, RESULTS, load_record, pairs_with, recorded, seed_bootstrap, u_over_ref  # noqa: E402


def record_at(rev: str, name: str, top: str) -> dict | None:
    """The cell record ``results/cells/<name>.json`` as committed at git revision ``rev`` of the
    repository at ``top`` (``repo_top``; None where it did not exist there)."""
    path = os.path.relpath(os.path.join(CELLS, f"{name}.json"), top)
    r = subprocess.run(["git", "show", f"{rev}:{path}"], cwd=top, capture_output=True, text=True)
    return json.loads(r.stdout) if r.returncode == 0 else None


def repo_top() -> str:
    """The root of the git repository holding the cell records."""
    return subprocess.check_output(["git", "rev-parse", "--show-toplevel"], cwd=CELLS, text=True).strip()


def same_but_lambda(before: dict, after: dict) -> bool:
    """Whether two records differ in lambda and nothing the comparison depends on: the same seeds
    and expert data (``pairs_with``), behaviour data, epochs, horizon and penalty estimator."""
    keys = ("behaviour_sha256", "epochs", "horizon", "penalty", "start_states", "rollouts")
    return (pairs_with(before, after) and all(before.get(k) == after.get(k) for k in keys)
            and before.get("penalty_coef") != after.get("penalty_coef"))


def shared_fits(rec: dict) -> list[str]:
    """The record's shared T_l fits in words (cache tag, epochs, stop, holdout MSE of the elites):
    two runs that loaded different fits under one cache tag (fits on different GPUs early-stop at
    different epochs) differ in T_l, not in lambda alone."""
    fits = rec.get("results", {}).get(rec.get("algo"), {}).get("model_fits") or []
    out = {(str(sh.get("tag"))[:8], sh.get("epochs"), sh.get("stop"), sh.get("holdout_mse_elites"))
           for sh in (f.get("shared_fit") or {} for f in fits) if sh}
    return [f"{t} {e} epochs ({s}, holdout MSE {m:.4f})" if isinstance(m, float) else f"{t} {e} epochs ({s})"
            for t, e, s, m in sorted(out, key=str)]


def compare(cell, before: dict, after: dict) -> dict:
    b, a = np.asarray(before["scores"], float), np.asarray(after["scores"], float)
    fits_b, fits_a = shared_fits(before), shared_fits(after)
    m, lo, hi = seed_bootstrap(a - b)
    return {"env": cell.env, "algo": cell.algo, "behaviour": cell.behaviour, "expert_trajs": cell.expert_trajs,
            "lambda_before": before.get("penalty_coef"), "lambda_after": after.get("penalty_coef"),
            "commit_before": str(before.get("commit"))[:7], "commit_after": str(after.get("commit"))[:7],
            "device_before": before.get("device"), "device_after": after.get("device"), "record_after": after.get("record_of") or cell.name,
            "seeds": after.get("seeds"), "scores_before": b.round(4).tolist(), "scores_after": a.round(4).tolist(),
            "paired_diff": {"mean": m, "lo": lo, "hi": hi, "per_seed": (a - b).round(4).tolist(),
                            "seeds_up": int((a > b).sum())},
            "u_over_ref_before": u_over_ref(before), "u_over_ref_after": u_over_ref(after),
            "shared_fit_before": fits_b, "shared_fit_after": fits_a, "lambda_alone": fits_b == fits_a}


def rows_for(rev: str, cells) -> tuple[list[dict], list[str]]:
    """The compared cells and the names of those skipped (no record before or now, the same
    lambda, or not pairing)."""
    rows, skipped, top = [], [], repo_top()
    for cell in cells:
        after, before = recorded(cell), record_at(rev, cell.name, top)
        if after and before and same_but_lambda(before, after):
            rows.append(compare(cell, before, after))
        else:
            skipped.append(cell.name)
    return rows, skipped


def tuning_diff(env: str, before: float, after: float) -> float | None:
    """What the tuning grid (``results/penalty_selection.json``, the paper preset's key
    ``<env>/aleatoric/sample``: tuning seeds, 3 trajectories) said of the same change: its final
    mean score at lambda ``after`` minus at ``before``; None where the grid lacks either."""
    sel = (load_record(os.path.join(RESULTS, PENALTY_SELECTION)) or {}).get("lambda", {}).get(f"{env}/aleatoric/sample")
    at = {float(g["penalty_coef"]): g["final_mean"] for g in (sel or {}).get("grid", [])}
    return at[after] - at[before] if before in at and after in at else None


def by_task(rows: list[dict]) -> dict:
    """Per task, over its rows that differ in lambda alone (``lambda_alone``; a task whose rows
    all ran another shared fit too is summarised over those, marked ``lambda_alone`` False)."""
    out = {}
    for env in sorted({r["env"] for r in rows}):
        mine = [r for r in rows if r["env"] == env]
        mine = [r for r in mine if r["lambda_alone"]] or mine
        per_seed = [d for r in mine for d in r["paired_diff"]["per_seed"]]
        lams = sorted({(r["lambda_before"], r["lambda_after"]) for r in mine})
        out[env] = {"lambda": lams, "sizes": [r["expert_trajs"] for r in mine],
                    "mean_paired_diff": float(np.mean([r["paired_diff"]["mean"] for r in mine])),
                    "seeds_up": sum(r["paired_diff"]["seeds_up"] for r in mine), "seeds": len(per_seed),
                    "tuning_diff": tuning_diff(env, *lams[0]) if len(lams) == 1 else None,
                    "lambda_alone": all(r["lambda_alone"] for r in mine)}
    return out


def markdown(rows: list[dict], tasks: dict, skipped: list[str], prov: dict, rev: str) -> str:
    f3 = lambda v: " / ".join(f"{x:.3f}" for x in v)  # noqa: E731
    rng = lambda v: f"{min(v):.2f}-{max(v):.2f}" if v else "-"  # noqa: E731
    lines = ["# Did the tuned lambda carry to Table 1?", "",
             f"Each Table 1 alg2 cell re-run at its task's new lambda beside its record at `{rev}` (the same seeds, "
             "expert subsets, datasets, epochs and horizon: the runs differ in lambda, in the GPU where the runs column "
             "names two, and in T_l where a row is listed below the table). Paired difference = "
             "after minus before per seed, mean [seed-bootstrap 95% interval]; U / U_ref = mean U along the training "
             "rollouts over its mean on the lane model's training data (range over lanes).", "",
             "| task | algo | expert trajs | lambda | scores before | scores after | paired difference | seeds up "
             "| U / U_ref before | U / U_ref after | runs |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        d = r["paired_diff"]
        lines.append(f"| {r['env']} | {r['algo']} {r['behaviour']} | {r['expert_trajs']} | {r['lambda_before']:g} -> "
                     f"{r['lambda_after']:g} | {f3(r['scores_before'])} | {f3(r['scores_after'])} | {d['mean']:+.3f} "
                     f"[{d['lo']:+.3f}, {d['hi']:+.3f}] | {d['seeds_up']} / {len(d['per_seed'])} | "
                     f"{rng(r['u_over_ref_before'] or [])} | {rng(r['u_over_ref_after'] or [])} | "
                     f"{r['commit_before']} ({r['device_before']}) -> {r['commit_after']} ({r['device_after']}) |")
    lines += ["", "Per task (mean of the sizes' paired differences; seeds that rose):", ""]
    for env, t in tasks.items():
        lam = ", ".join(f"{a:g} -> {b:g}" for a, b in t["lambda"])
        said = ("" if t["tuning_diff"] is None else
                f"; the tuning grid (seeds 10-12, 3 trajectories, `w` data) said {t['tuning_diff']:+.3f}")
        also = "" if t["lambda_alone"] else " (not lambda alone: the shared T_l differs too, see below)"
        lines.append(f"* {env} (lambda {lam}): {t['mean_paired_diff']:+.3f} over sizes {t['sizes']}, "
                     f"{t['seeds_up']} of {t['seeds']} seeds up{said}{also}")
    other_fit = [r for r in rows if not r["lambda_alone"]]
    if other_fit:
        lines += ["", "Rows whose runs also loaded another shared T_l (the same cache tag, fitted on different "
                  "machines):", ""]
        lines += [f"* {r['env']} {r['expert_trajs']} trajectories: before {'; '.join(r['shared_fit_before'])}, "
                  f"after {'; '.join(r['shared_fit_after'])}" for r in other_fit]
    if skipped:
        lines += ["", "Not compared (no record before or now, the same lambda, or another setting): "
                  + ", ".join(skipped) + "."]
    lines += ["", f"Command: `{prov['command']}`, commit {prov['commit']}, {prov['device']}, {prov['wall_s']} s."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> dict:
    import table1

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before-rev", required=True, help="git revision whose cell records are the 'before' side")
    ap.add_argument("--out", default=os.path.join(RESULTS, "lambda_change"), help="output path without extension")
    ap.add_argument("--behaviours", nargs="+", choices=("w", "n"), default=["w", "n"],
                    help="only the alg2 cells on these behaviour datasets (each dataset's re-run in its own file)")
    args = ap.parse_args(argv)
    t0 = time.time()
    if subprocess.run(["git", "rev-parse", "--verify", "--quiet", args.before_rev + "^{commit}"], cwd=repo_top(),
                      capture_output=True).returncode:
        raise SystemExit(f"--before-rev {args.before_rev}: not a commit of this repository")
    cells = [table1.cell_of(env, n, col) for env in table1.ENVS for n in table1.TRAJS
             for col in table1.COLUMNS if col.startswith("alg2")]
    cells = [c for c in cells if c.behaviour in args.behaviours]
    rows, skipped = rows_for(args.before_rev, cells)
    if not rows:
        raise SystemExit(f"no Table 1 alg2 cell was re-run at another lambda since {args.before_rev}")
    tasks = by_task(rows)
    from mboil_jax.util.io import atomic_write_json, atomic_write_text
    from mboil_jax.util.provenance import record

    prov = record(t0, "python experiments/lambda_change.py")
    out = {"before_rev": args.before_rev, "rows": rows, "tasks": tasks, "skipped": skipped, **prov}
    atomic_write_json(args.out + ".json", out)
    atomic_write_text(args.out + ".md", markdown(rows, tasks, skipped, prov, args.before_rev))
    return out


if __name__ == "__main__":
    main()
