"""Table 2: Algorithm 2 (behaviour w, 3 expert trajectories) with rollouts started from
d0 (initial), expert, behaviour or arbitrary states, on the three tasks.

    python experiments/table2.py [--envs hopper] [--starts initial behaviour] [--preset paper]

Writes experiments/results/table2.{json,md}. Finished cells are skipped.
"""

from __future__ import annotations

import argparse
import os

from common import RUNS, is_done, Cell, fmt, not_run, paper_reference, row, run_cell, write_results

STARTS = ["initial", "expert", "behaviour", "arbitrary"]
ENVS = ["hopper", "halfcheetah", "walker2d"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--envs", nargs="*", default=ENVS)
    ap.add_argument("--starts", nargs="*", default=STARTS)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--runs-root", default=os.path.join(RUNS, "table2"))
    ap.add_argument("--plan-only", action="store_true", help="write the table from finished cells only")
    args = ap.parse_args()
    ref = paper_reference()["table2_start_states_alg2_w_3traj"]
    md = ["| env | " + " | ".join(f"{s} (ours) | {s} (paper)" for s in STARTS) + " |", "|" + "---|" * (1 + 2 * len(STARTS))]
    rows, partial = [], False
    for env in ENVS:
        cells = []
        for start in STARTS:
            cell = Cell(env, "alg2", "w", 3, tuple(range(args.seeds)), start_states=start)
            wanted = env in args.envs and start in args.starts
            done = is_done(cell, args.runs_root)
            summary = run_cell(cell, args.runs_root, args.preset) if (wanted and not args.plan_only) or done else None
            r = row(summary) if summary else not_run(cell, "failed" if wanted and not args.plan_only else "not selected in this invocation")
            partial |= summary is None
            rows.append(r)
            p = ref[env][start]
            cells.append(f"{fmt(r['mean'], r['std'])} | {p[0]:.2f} ± {p[1]:.2f}")
        md.append(f"| {env} | " + " | ".join(cells) + " |")
    write_results("table2", rows, "\n".join(md) + "\n", partial)


if __name__ == "__main__":
    main()
