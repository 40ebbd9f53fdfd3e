"""Collects the summary.json of finished runs made outside the table scripts (checks,
ablations) into results/<name>.{json,md}: one row per run with its settings, scores,
the BC trained beside it, U along rollouts, the evaluation curve, its provenance and the
run's full settings (``config``: its config.json, null for a run directory without one).

    python experiments/summarise_runs.py NAME RUN_DIR [RUN_DIR ...] [--title "..."] [--merge]

``--merge`` keeps the rows already in results/NAME.json (a run directory that no longer
exists, e.g. on another machine) and replaces only those whose command is one of the new
runs'; without it the file holds exactly the runs named.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from common import RESULTS  # noqa: E402

SETTINGS = ("env", "algo", "behaviour", "expert_trajs", "epochs", "horizon", "start_states", "penalty", "penalty_coef",
            "penalty_scale")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("name")
    ap.add_argument("run_dirs", nargs="+")
    ap.add_argument("--title", default=None)
    ap.add_argument("--merge", action="store_true",
                    help="keep results/NAME.json's rows whose command is not among the new runs'")
    args = ap.parse_args()
    from mboil_jax.util.io import atomic_write_json, atomic_write_text

    rows = []
    for rd in args.run_dirs:
        path = os.path.join(rd, "summary.json")
        if not os.path.exists(path):
            sys.exit(f"{rd}: no summary.json (the run is not finished)")
        with open(path) as f:
            s = json.load(f)
        cfg_path = os.path.join(rd, "config.json")
        cfg = None
        if os.path.exists(cfg_path):
            with open(cfg_path) as f:
                cfg = json.load(f)
        res = s.get("results", {}).get(s["algo"], {})
        bc = s.get("results", {}).get("bc", {}).get("scores")
        rows.append({**{k: s.get(k) for k in SETTINGS}, "seeds": s["seeds"], "scores": s["scores"], "mean": s["mean"],
                     "std": s["std"], "bc_scores": bc, "uncertainty_mean": res.get("uncertainty_mean"),
                     "penalty_ref": [f.get("penalty_ref") for f in res.get("model_fits", [])],
                     "evals": [(e["epoch"], float(np.mean(e["scores"]))) for e in res.get("evals", [])],
                     "command": s["command"], "commit": s["commit"], "device": s["device"], "wall_s": s["wall_s"],
                     "expert_sha256": s.get("expert_sha256"), "behaviour_sha256": s.get("behaviour_sha256"),
                     "true_env_sim": s.get("true_env_sim"), "config": cfg})
    out_json = os.path.join(RESULTS, f"{args.name}.json")
    if args.merge and os.path.exists(out_json):
        with open(out_json) as f:
            old = json.load(f)
        if not isinstance(old, list) or not all(isinstance(r, dict) and "command" in r for r in old):
            sys.exit(f"{out_json}: expected a list of rows with a 'command' field (a summarise_runs.py file)")
        new = {r["command"] for r in rows}
        rows = [r for r in old if r["command"] not in new] + rows
    atomic_write_json(out_json, rows)
    md = [f"# {args.title or args.name}", "",
          "| env | algo | trajs | epochs | penalty | score | bc beside it | U along rollouts | U_ref | evaluations (epoch: score) |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        pen = f"{r['penalty']} {r['penalty_coef']} ({r['penalty_scale'] or 'none'})"
        bc = "" if not r["bc_scores"] else f"{np.mean(r['bc_scores']):.3f} ± {np.std(r['bc_scores']):.3f}"
        u = "" if not r["uncertainty_mean"] else f"{np.mean(r['uncertainty_mean']):.3f}"
        ref = ", ".join(f"{x:.3f}" for x in r["penalty_ref"] if x is not None)
        ev = ", ".join(f"{e}: {v:.2f}" for e, v in r["evals"])
        md.append(f"| {r['env']} | {r['algo']} | {r['expert_trajs']} | {r['epochs']} | {pen} | {r['mean']:.3f} ± "
                  f"{r['std']:.3f} | {bc} | {u} | {ref} | {ev} |")
    md += ["", "Runs:", ""] + [f"* seeds {r['seeds']}, {r['device']}, commit {str(r['commit'])[:12]}, {r['wall_s']} s: "
                              f"`{r['command']}`" for r in rows]
    atomic_write_text(os.path.join(RESULTS, f"{args.name}.md"), "\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
