"""Rollout-length and penalty study: Algorithm 2 (behaviour w, 3 expert trajectories) with
H in {1, 5, 10, 15, 25} at the task's tuned lambda (``results/penalty_selection.json``, as every
table's cells; H = 10 is then Table 1's 3-trajectory cell itself), and the other lambdas of
{0, 0.05, 0.2} at H = 10, reporting the mean U along the training rollouts (last chunk) beside
the score.

    python experiments/horizon.py [--envs hopper] [--horizons 1 5 10] [--preset paper]

Writes experiments/results/horizon.{json,md,png} (the PNG: score against H, and score
against lambda, per task with recorded cells). Finished cells are skipped.
"""

from __future__ import annotations

import os

import numpy as np
from common import (Cell, cell_result, execute, fit_summary, fmt_row, parser, recorded, stale_cells, tuned_penalty,
                    write_results)

from mboil_jax.run.config import DEFAULT_PENALTY_COEF

HORIZONS = [1, 5, 10, 15, 25]
ENVS = ["hopper", "halfcheetah", "walker2d"]
PENALTY_GRID = (0.0, 0.05, 0.2)
"""the lambdas (times U / U_ref) of the penalty study at H = 10, less the task's tuned one"""
TUNED = None
"""a plan entry's lambda when the cell sets none: it runs with its task's tuned lambda"""


def tuned_lambda(env: str, penalty: str = "aleatoric") -> float | None:
    """The task's tuned lambda (``common.tuned_penalty``), None where it has none recorded."""
    t = tuned_penalty(env, penalty)
    return None if t is None else t["penalty_coef"]


def plan(env: str, penalty: str = "aleatoric") -> list[tuple[str, int, float | None]]:
    """(study, H, lambda) of the task's cells: the horizons at its tuned lambda (``TUNED``: the
    cell sets no lambda), then the other lambdas of ``PENALTY_GRID`` at H = 10. A task without a
    tuned lambda runs the horizons at the default one."""
    tuned = tuned_lambda(env, penalty)
    if tuned is None:
        default = DEFAULT_PENALTY_COEF[(penalty, "data")]
        return [("horizon", h, default) for h in HORIZONS] + [("penalty", 10, c) for c in PENALTY_GRID if c != default]
    return [("horizon", h, TUNED) for h in HORIZONS] + [("penalty", 10, c) for c in PENALTY_GRID
                                                        if abs(c - tuned) > 1e-12]


def cell_of(env: str, h: int, c: float | None, seeds: int = 3, penalty: str = "aleatoric") -> Cell:
    """The study's cell; with ``c`` TUNED and the default estimator it is the same cell as
    Table 1's at 3 trajectories when H = 10 (the runners give it the tuned lambda)."""
    if c is TUNED:
        return Cell(env, "alg2", "w", 3, tuple(range(seeds)), horizon=h,
                    extra=() if penalty == "aleatoric" else ("--penalty", penalty))
    return Cell(env, "alg2", "w", 3, tuple(range(seeds)), horizon=h, extra=("--penalty", penalty, "--penalty-coef", str(c)))


def legacy_cells(envs=ENVS, seeds: int = 3, penalty: str = "aleatoric") -> list[Cell]:
    """The cells of the study as it was before it took the tuned lambda: every H at the default
    lambda and 0 / 4 x default at H = 10, each naming its lambda (their records are superseded)."""
    lam = DEFAULT_PENALTY_COEF[(penalty, "data")]
    return [Cell(e, "alg2", "w", 3, tuple(range(seeds)), horizon=h, extra=("--penalty", penalty, "--penalty-coef", str(c)))
            for e in envs for h, c in [(h, lam) for h in HORIZONS] + [(10, 0.0), (10, 4 * lam)]]


def cells(envs=ENVS, horizons=HORIZONS, seeds: int = 3, penalty: str = "aleatoric") -> list[Cell]:
    """Every selected cell of the horizon and penalty study."""
    return [cell_of(e, h, c, seeds, penalty) for e in envs for study, h, c in plan(e, penalty)
            if study == "penalty" or h in horizons]


def main():
    ap = parser(__doc__, "horizon", ["hopper"])
    ap.add_argument("--horizons", nargs="*", type=int, default=HORIZONS)
    ap.add_argument("--penalty", default="aleatoric")
    args = ap.parse_args()
    rows, partial = [], False
    md = [f"| env | study | H | lambda ({args.penalty}) | score (ours) | mean U along rollouts | "
          "T_l's error on the policy's own true-env transitions (BC's) | model fits, epochs (stop) |",
          "|---|---|---|---|---|---|---|---|"]
    execute(cells(args.envs, args.horizons, args.seeds, args.penalty), args)
    for env in ENVS:
        for study, h, c in plan(env, args.penalty):
            cell = cell_of(env, h, c, args.seeds, args.penalty)
            r, ok = cell_result(cell, args, env in args.envs and (study == "penalty" or h in args.horizons))
            r["study"] = study
            partial |= not ok
            rows.append(r)
            u = r.get("uncertainty_mean")
            u_txt = "not run" if u is None else f"{np.mean(u):.3f}"
            rec = recorded(cell) if ok else None
            lam = f"{c:g}" if c is not TUNED else f"{tuned_lambda(env, args.penalty):g} (tuned)"
            if r.get("lambda_tuned_now") is not None:  # a record of the task's earlier lambda (cell_result)
                lam = f"{r['penalty_coef']:g} (stale: tuned now {r['lambda_tuned_now']:g})"
            fits = fit_summary(rec) if rec else "not run"
            name = (rec or {}).get("record_of", cell.name)
            md.append(f"| {env} | {study} | {h} | {lam} | {fmt_row(r)} | {u_txt} | {policy_error_txt(env, name, r)} "
                      f"| {fits} |")
    md += against_the_paper(rows)
    md += stale_cells(cells(seeds=args.seeds, penalty=args.penalty) + legacy_cells(seeds=args.seeds, penalty=args.penalty))
    # H = 10 at the tuned lambda is one cell of both studies (and Table 1's): listed once, under 'horizon'
    write_results("horizon", rows, "\n".join(md) + "\n", partial)
    _plot(rows)


PAPER_RANGE = (5, 15)
"""the rollout lengths the paper reports work well (appendix, 'Rollout Length'); shorter ones bias
the rollouts' state distribution, longer ones compound T_l's error"""


def against_the_paper(rows: list[dict]) -> list[str]:
    """Per task and lambda (each record's own, the tuned one or one since replaced; H compared at
    one lambda only): the best recorded H inside ``PAPER_RANGE`` against each recorded H outside it, the difference of means with its 95% seed-bootstrap interval (the paper
    gives no numbers for this study, only the range)."""
    from common import diff_bootstrap, order_verdict

    out = ["", "## Against the paper", "",
           f"The paper finds {PAPER_RANGE[0]} <= H <= {PAPER_RANGE[1]} works well (too short a rollout biases its "
           "state distribution, too long a one compounds T_l's error) and gives no numbers; per task, the best "
           "recorded H in that range against each recorded H outside it (difference of means, 95% seed-bootstrap "
           "interval; 'tie': it covers 0).", ""]
    for env in ENVS:  # H compared at one lambda at a time: the records' own lambda, tuned or since replaced
        done = [r for r in rows if r["env"] == env and r.get("scores") is not None and r.get("penalty_coef") is not None]
        texts = []
        for lam in sorted({float(r["penalty_coef"]) for r in done}):
            hs = {r["horizon"]: r for r in done if abs(float(r["penalty_coef"]) - lam) < 1e-9}
            inside = [h for h in hs if PAPER_RANGE[0] <= h <= PAPER_RANGE[1]]
            outside = sorted(h for h in hs if h not in inside)
            if not inside or not outside:
                continue
            best = max(inside, key=lambda h: hs[h]["mean"])
            parts = []
            for h in outside:
                d, lo, hi = diff_bootstrap(hs[best]["scores"], hs[h]["scores"])
                v = order_verdict(lo, hi)
                parts.append(f"H = {best} > H = {h}: {'agrees' if v == 'yes' else 'disagrees' if v == 'no' else 'tie'} "
                             f"({d:+.2f} [{lo:+.2f}, {hi:+.2f}])")
            tuned = abs(lam - tuned_lambda(env)) < 1e-9 if tuned_lambda(env) is not None else False
            texts.append(f"at lambda {lam:g} ({'tuned' if tuned else 'not the tuned value'}), best in range "
                         f"H = {best} ({hs[best]['mean']:.2f}); " + "; ".join(parts))
        if not texts:
            recorded_hs = sorted({r["horizon"] for r in done})
            texts = [f"not enough H run at one lambda to compare (recorded: {', '.join(map(str, recorded_hs)) or 'none'})"]
        out.append(f"* **{env}**: " + "; ".join(texts) + ".")
    return out


def policy_error_txt(env: str, cell_name: str, row: dict) -> str:
    """The seed-mean one-step error of T_l on the cell's trained policies' own true-env transitions and
    on the BC's beside them (``penalty_error.py``'s results/penalty_error_ENV.json), or 'not measured'
    (also where the measured policies are not the record's: their seed scores differ from ``row``'s)."""
    from common import measured_this_record, penalty_error_rows

    rows = [r for r in penalty_error_rows(env) if r["cell"] == cell_name]
    if not measured_this_record(rows, row):
        return "not measured"
    return (f"{np.mean([r['policy']['error_mean'] for r in rows]):.3f} ({np.mean([r['bc']['error_mean'] for r in rows]):.3f}), "
            f"{len(rows)} seeds")


def _plot(rows):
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
        # the lambda axis: the penalty cells plus the H = 10 cell at the tuned lambda (its record's)
        ls = sorted((r["penalty_coef"], r["mean"], r["std"]) for r in done if r["env"] == env and r.get("penalty_coef")
                    is not None and (r["study"] == "penalty" or r["horizon"] == 10))
        for ax, pts in ((ax_h, hs), (ax_l, ls)):
            if pts:
                x, m, sd = zip(*pts)
                ax.errorbar(x, m, yerr=sd, marker="o", capsize=3, label=env, color=f"C{i}")
    ax_h.set_xlabel("rollout length H")
    ax_h.set_title("score vs H (each task's tuned lambda)")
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
