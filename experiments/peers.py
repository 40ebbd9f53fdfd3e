"""The methods a user would pick instead of Algorithm 2: DWBC, DemoDICE and ISW-BC beside BC,
on the paper's behaviour data (w, n) and on the literature's mixed data (mix: expert +
random episodes), at 1 / 3 / 10 expert trajectories.

Every cell trains from the datasets alone (no model, no environment: the 2-core CPU
suffices), seeds 0 .. N-1 vmapped, BC's actor, step budget (--bc-steps) and final
evaluation (50 episodes). The cells of one (task, method, data) run as one batch (their
seeds are lanes of one computation). Algorithm 2's column is read from Table 1's records
where they exist (the mix cells need a GPU: marked pending). Per cell: our normalised
score, the D4RL-normalised score, and a seed-bootstrap 95% interval of the method minus BC
(paired: seed s gives both the same expert subset).

    python experiments/peers.py [--envs hopper] [--behaviours mix] [--trajs 1] [--algos dwbc] [--seeds 5]
    python experiments/peers.py --plan-only     # rebuild peers.{md,json,png} from the records

Writes experiments/results/peers.{json,md,png}; cell records in experiments/results/cells/.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import RESULTS, Cell, cell_result, execute, parser, recorded, seed_bootstrap, write_results  # noqa: E402

METHODS = ("bc", "dwbc", "demodice", "iswbc")
BEHAVIOURS = ("w", "n", "mix")
TRAJS = (1, 3, 10)
ENVS = ("hopper", "halfcheetah", "walker2d")


DEMOS = ("--expert-demos", "sampled")
"""named in every cell (and its record's name): the sampled demonstrations, the trainer's
default since 2026-12-16 (Table 1's BC cells used the deterministic ones)"""


def cells(args, algos=None) -> list[Cell]:
    return [Cell(env, m, beh, n, tuple(range(args.seeds)), extra=DEMOS)
            for env in args.envs for beh in args.behaviours for m in (algos or args.algos) for n in args.trajs]


def alg2_record(env: str, beh: str, n: int) -> dict | None:
    """Table 1's Algorithm 2 cell (behaviour starts, H = 10), if recorded."""
    return recorded(Cell(env, "alg2", beh, n, ()))


def table(rows: list[dict], args) -> str:
    out = ["Normalised score, mean ± std over seeds [D4RL-normalised]; Δ: method − BC over paired seeds with "
           "its seed-bootstrap 95% interval. alg2: Table 1's record where one exists (5 seeds, GPU; its "
           "demonstrations and penalty as table1.md says: the deterministic demonstrations, and on walker2d and "
           "halfcheetah the constant-U penalty of the records before the uncertainty fix).", ""]
    by = {(r["env"], r["behaviour"], r["expert_trajs"], r["algo"]): r for r in rows}
    for env in args.envs:
        out += [f"## {env}", "", "| data | trajectories | " + " | ".join(METHODS) + " | alg2 |",
                "|---|---|" + "---|" * (len(METHODS) + 1)]
        for beh in args.behaviours:
            for n in args.trajs:
                bc = by.get((env, beh, n, "bc"))
                cells_md = []
                for m in METHODS:
                    r = by.get((env, beh, n, m))
                    if not r or r.get("mean") is None:
                        cells_md.append("not run")
                        continue
                    txt = f"{r['mean']:.3f} ± {r['std']:.3f}"
                    if r.get("d4rl"):
                        txt += f" [{r['d4rl'][0]:.3f}]"
                    if m != "bc" and bc and bc.get("scores") and len(bc["scores"]) == len(r["scores"]):
                        m, lo, hi = seed_bootstrap(np.asarray(r["scores"], float) - np.asarray(bc["scores"], float))
                        r["minus_bc"] = {"mean": m, "ci95": [lo, hi]}
                        txt += f"; Δ {m:+.3f} [{lo:+.3f}, {hi:+.3f}]"
                    cells_md.append(txt)
                a2 = alg2_record(env, beh, n)
                cells_md.append("pending (GPU)" if a2 is None else f"{a2['mean']:.3f} ± {a2['std']:.3f}")
                out.append(f"| {beh} | {n} | " + " | ".join(cells_md) + " |")
        out.append("")
    return "\n".join(out) + "\n"


def plot(rows: list[dict], args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(args.envs), len(args.behaviours), figsize=(4 * len(args.behaviours),
                                                                             3 * len(args.envs)), squeeze=False)
    by = {(r["env"], r["behaviour"], r["expert_trajs"], r["algo"]): r for r in rows}
    for i, env in enumerate(args.envs):
        for j, beh in enumerate(args.behaviours):
            ax = axes[i][j]
            for k, m in enumerate(METHODS):
                xs, ms, ss = [], [], []
                for t, n in enumerate(args.trajs):
                    r = by.get((env, beh, n, m))
                    if r and r.get("mean") is not None:
                        xs.append(t + (k - 1.5) * 0.18)
                        ms.append(r["mean"])
                        ss.append(r["std"])
                if xs:
                    ax.bar(xs, ms, 0.18, yerr=ss, label=m, capsize=2)
            ax.set_xticks(range(len(args.trajs)), [str(n) for n in args.trajs])
            ax.set_title(f"{env}, {beh}")
            ax.set_xlabel("expert trajectories")
            ax.set_ylabel("normalised score")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(RESULTS, "peers.png"), dpi=100)


def main():
    ap = parser(__doc__.split("\n")[0], "peers", list(ENVS), seeds=5)
    ap.add_argument("--behaviours", nargs="*", default=list(BEHAVIOURS), choices=list(BEHAVIOURS))
    ap.add_argument("--trajs", nargs="*", type=int, default=list(TRAJS))
    ap.add_argument("--algos", nargs="*", default=list(METHODS), choices=list(METHODS),
                    help="the methods to run in this invocation (the table always shows all)")
    args = ap.parse_args()
    if not args.train_args:
        args.train_args = "--no-compare-bc"  # BC is its own column (its own cell), not trained beside each method
    execute(cells(args), args)
    # the table is always the whole grid (an invocation that runs part of it must not shrink it)
    grid = argparse.Namespace(**{**vars(args), "envs": list(ENVS), "behaviours": list(BEHAVIOURS), "trajs": list(TRAJS)})
    shown = cells(grid, METHODS)
    chosen = set(cells(args))
    rows, partial = [], False
    for c in shown:
        r, done = cell_result(c, args, c in chosen)
        rows.append(r)
        partial |= not done
    md = table(rows, grid)
    write_results("peers", rows, md, partial)
    plot(rows, grid)
    print(md)


if __name__ == "__main__":
    main()
