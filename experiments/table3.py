"""Table 3: BC vs Algorithm 2 with a model fitted on the 3 given expert trajectories only
(alg2_expert, rollouts from expert states) vs Algorithm 2 with behaviour w.

    python experiments/table3.py [--envs hopper] [--preset paper]

Writes experiments/results/table3.{json,md}. Finished cells are skipped (cells shared
with Table 1 are read from its run directories when --runs-root is the same).
"""

from __future__ import annotations

import argparse
import os

from common import RUNS, is_done, Cell, fmt, not_run, paper_reference, row, run_cell, write_results

COLUMNS = {"bc": ("bc", "w"), "alg2_expert": ("alg2_expert", "none"), "alg2_w": ("alg2", "w")}
ENVS = ["hopper", "halfcheetah", "walker2d"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--envs", nargs="*", default=ENVS)
    ap.add_argument("--algos", nargs="*", default=list(COLUMNS))
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--bc-seeds", type=int, default=20)
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--runs-root", default=os.path.join(RUNS, "table1"))
    ap.add_argument("--plan-only", action="store_true", help="write the table from finished cells only")
    args = ap.parse_args()
    ref = paper_reference()["table3_expert_only_3traj"]
    md = ["| env | " + " | ".join(f"{c} (ours) | {c} (paper)" for c in COLUMNS) + " |", "|" + "---|" * (1 + 2 * len(COLUMNS))]
    rows, partial = [], False
    for env in ENVS:
        cells = []
        for col, (algo, beh) in COLUMNS.items():
            seeds = tuple(range(args.bc_seeds if algo == "bc" else args.seeds))
            cell = Cell(env, algo, beh, 3, seeds, start_states="expert" if algo == "alg2_expert" else "behaviour")
            wanted = env in args.envs and col in args.algos
            done = is_done(cell, args.runs_root)
            summary = run_cell(cell, args.runs_root, args.preset) if (wanted and not args.plan_only) or done else None
            r = row(summary) if summary else not_run(cell, "failed" if wanted and not args.plan_only else "not selected in this invocation")
            r["column"] = col
            partial |= summary is None
            rows.append(r)
            p = ref[env][col]
            cells.append(f"{fmt(r['mean'], r['std'])} | {p[0]:.2f} ± {p[1]:.2f}")
        md.append(f"| {env} | " + " | ".join(cells) + " |")
    write_results("table3", rows, "\n".join(md) + "\n", partial)


if __name__ == "__main__":
    main()
