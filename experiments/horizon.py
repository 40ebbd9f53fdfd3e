"""Rollout-length and penalty study: Algorithm 2 (behaviour w, 3 expert trajectories) with
H in {1, 5, 10, 15, 25}, and lambda in {0, default, 4 x default} at H = 10, reporting the
mean U along the training rollouts (last chunk) beside the score.

    python experiments/horizon.py [--envs hopper] [--horizons 1 5 10] [--preset paper]

Writes experiments/results/horizon.{json,md}. Finished cells are skipped.
"""

from __future__ import annotations


import numpy as np
from common import Cell, cell_result, execute, fmt, parser, write_results

from mboil_jax.config import DEFAULT_PENALTY_COEF

HORIZONS = [1, 5, 10, 15, 25]
ENVS = ["hopper", "halfcheetah", "walker2d"]


def main():
    ap = parser(__doc__, "horizon", ["hopper"])
    ap.add_argument("--horizons", nargs="*", type=int, default=HORIZONS)
    ap.add_argument("--penalty", default="aleatoric")
    args = ap.parse_args()
    lam = DEFAULT_PENALTY_COEF[(args.penalty, "data")]
    seeds = tuple(range(args.seeds))
    plan = [("horizon", h, lam) for h in HORIZONS] + [("penalty", 10, c) for c in (0.0, 4 * lam)]
    rows, partial = [], False
    md = [f"| env | study | H | lambda ({args.penalty}) | score (ours) | mean U along rollouts |", "|---|---|---|---|---|---|"]
    def cell_of(env, h, c):
        return Cell(env, "alg2", "w", 3, seeds, horizon=h, extra=("--penalty", args.penalty, "--penalty-coef", str(c)))

    execute([cell_of(e, h, c) for e in args.envs for study, h, c in plan if study == "penalty" or h in args.horizons],
            args)
    for env in ENVS:
        for study, h, c in plan:
            cell = cell_of(env, h, c)
            r, ok = cell_result(cell, args, env in args.envs and (study == "penalty" or h in args.horizons))
            r["study"] = study
            partial |= not ok
            rows.append(r)
            u = r.get("uncertainty_mean")
            u_txt = "not run" if u is None else f"{np.mean(u):.3f}"
            md.append(f"| {env} | {study} | {h} | {c:g} | {fmt(r['mean'], r['std'])} | {u_txt} |")
    # H = 10 at the default lambda is one cell of both studies: listed once, under 'horizon'
    write_results("horizon", rows, "\n".join(md) + "\n", partial)


if __name__ == "__main__":
    main()
