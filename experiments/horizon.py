"""Rollout-length and penalty study: Algorithm 2 (behaviour w, 3 expert trajectories) with
H in {1, 5, 10, 15, 25}, and lambda in {0, default, 4 x default} at H = 10, reporting the
mean U along the training rollouts (last chunk) beside the score.

    python experiments/horizon.py [--envs hopper] [--horizons 1 5 10] [--preset paper]

Writes experiments/results/horizon.{json,md,png} (the PNG: score against H, and score
against lambda, per task with recorded cells). Finished cells are skipped.
"""

from __future__ import annotations

import os

import numpy as np
from common import Cell, cell_result, execute, fmt_row, parser, write_results, stale_cells

from mboil_jax.run.config import DEFAULT_PENALTY_COEF

HORIZONS = [1, 5, 10, 15, 25]
ENVS = ["hopper", "halfcheetah", "walker2d"]


def plan(penalty: str = "aleatoric") -> list[tuple[str, int, float]]:
    """(study, H, lambda) of every cell: the horizons at the default lambda, then lambda 0
    and 4 x default at H = 10."""
    lam = DEFAULT_PENALTY_COEF[(penalty, "data")]
    return [("horizon", h, lam) for h in HORIZONS] + [("penalty", 10, c) for c in (0.0, 4 * lam)]


def cell_of(env: str, h: int, c: float, seeds: int = 3, penalty: str = "aleatoric") -> Cell:
    return Cell(env, "alg2", "w", 3, tuple(range(seeds)), horizon=h, extra=("--penalty", penalty, "--penalty-coef", str(c)))


def cells(envs=ENVS, horizons=HORIZONS, seeds: int = 3, penalty: str = "aleatoric") -> list[Cell]:
    """Every selected cell of the horizon and penalty study."""
    return [cell_of(e, h, c, seeds, penalty) for e in envs for study, h, c in plan(penalty)
            if study == "penalty" or h in horizons]


def main():
    ap = parser(__doc__, "horizon", ["hopper"])
    ap.add_argument("--horizons", nargs="*", type=int, default=HORIZONS)
    ap.add_argument("--penalty", default="aleatoric")
    args = ap.parse_args()
    lam = DEFAULT_PENALTY_COEF[(args.penalty, "data")]
    rows, partial = [], False
    md = [f"| env | study | H | lambda ({args.penalty}) | score (ours) | mean U along rollouts |", "|---|---|---|---|---|---|"]
    execute(cells(args.envs, args.horizons, args.seeds, args.penalty), args)
    for env in ENVS:
        for study, h, c in plan(args.penalty):
            cell = cell_of(env, h, c, args.seeds, args.penalty)
            r, ok = cell_result(cell, args, env in args.envs and (study == "penalty" or h in args.horizons))
            r["study"] = study
            partial |= not ok
            rows.append(r)
            u = r.get("uncertainty_mean")
            u_txt = "not run" if u is None else f"{np.mean(u):.3f}"
            md.append(f"| {env} | {study} | {h} | {c:g} | {fmt_row(r)} | {u_txt} |")
    md += stale_cells(cells(seeds=args.seeds, penalty=args.penalty))
    # H = 10 at the default lambda is one cell of both studies: listed once, under 'horizon'
    write_results("horizon", rows, "\n".join(md) + "\n", partial)
    _plot(rows, lam)


def _plot(rows, lam):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from common import RESULTS

    done = [r for r in rows if r["mean"] is not None]
    if not done:
        return
    fig, (ax_h, ax_l) = plt.subplots(1, 2, figsize=(10, 3.5))
    for i, env in enumerate(ENVS):
        hs = sorted((r["horizon"], r["mean"], r["std"]) for r in done if r["env"] == env and r["study"] == "horizon")
        # the lambda axis: the penalty cells plus the H = 10 cell at the default lambda
        ls = sorted([(r["penalty_coef"], r["mean"], r["std"]) for r in done if r["env"] == env and r["study"] == "penalty"]
                    + [(lam, r["mean"], r["std"]) for r in done if r["env"] == env and r["study"] == "horizon"
                       and r["horizon"] == 10])
        for ax, pts in ((ax_h, hs), (ax_l, ls)):
            if pts:
                x, m, sd = zip(*pts)
                ax.errorbar(x, m, yerr=sd, marker="o", capsize=3, label=env, color=f"C{i}")
    ax_h.set_xlabel("rollout length H")
    ax_h.set_title("score vs H (lambda default)")
    ax_l.set_xlabel("lambda (U / U_ref)")
    ax_l.set_title("score vs lambda (H = 10)")
    for ax in (ax_h, ax_l):
        ax.set_ylabel("normalised score")
        ax.set_ylim(min(0.0, ax.get_ylim()[0]), max(1.05, ax.get_ylim()[1]))  # the whole score range, not a zoom
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(RESULTS, "horizon.png"), dpi=100)


if __name__ == "__main__":
    main()
