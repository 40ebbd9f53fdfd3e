"""Table 3: BC vs Algorithm 2 with a model fitted on the 3 given expert trajectories only
(alg2_expert, rollouts from expert states) vs Algorithm 2 with behaviour w.

    python experiments/table3.py [--envs hopper] [--preset paper]

Writes experiments/results/table3.{json,md}. Finished cells are skipped (cells shared
with Table 1 are read from its run directories when --runs-root is the same).
"""

from __future__ import annotations


from common import Cell, cell_result, execute, ours_vs_paper, paper_reference, parser, superseded_cells, write_results, stale_cells

from mboil_jax.method.variants import VARIANTS

COLUMNS = {"bc": ("bc", "w"), "alg2_expert": ("alg2_expert", "none"), "alg2_w": ("alg2", "w")}
ENVS = ["hopper", "halfcheetah", "walker2d"]


def cell_of(env: str, col: str, seeds: int = 3, bc_seeds: int = 20) -> Cell:
    algo, beh = COLUMNS[col]
    v = VARIANTS[algo]
    return Cell(env, algo, beh, 3, tuple(range(seeds if v.trains_policy else bc_seeds)), start_states=v.start_states)


def cells(envs=ENVS, algos=tuple(COLUMNS), seeds: int = 3, bc_seeds: int = 20) -> list[Cell]:
    """Every selected cell of Table 3 (3 trajectories)."""
    return [cell_of(e, c, seeds, bc_seeds) for e in envs for c in algos]


def main():
    ap = parser(__doc__, "table1", ENVS, bc_seeds=True)
    ap.add_argument("--algos", nargs="*", default=list(COLUMNS))
    args = ap.parse_args()
    ref = paper_reference()["table3_expert_only_3traj"]
    md = ["| env | " + " | ".join(f"{c} (ours) | {c} (paper)" for c in COLUMNS) + " |", "|" + "---|" * (1 + 2 * len(COLUMNS))]
    rows, partial = [], False

    execute(cells(args.envs, args.algos, args.seeds, args.bc_seeds), args)
    for env in ENVS:
        row_cells = []
        for col in COLUMNS:
            cell = cell_of(env, col, args.seeds, args.bc_seeds)
            r, ok = cell_result(cell, args, env in args.envs and col in args.algos)
            r["column"] = col
            partial |= not ok
            rows.append(r)
            row_cells.append(ours_vs_paper(r, ref[env][col]))
        md.append(f"| {env} | " + " | ".join(row_cells) + " |")
    md += superseded_cells("cells_underfit_model", "alg2_expert with a model fit of 300 gradient steps: "
                           "`--model-max-epochs 30` without a minimum of steps per epoch")
    md += stale_cells(cells(seeds=args.seeds, bc_seeds=args.bc_seeds))
    write_results("table3", rows, "\n".join(md) + "\n", partial)


if __name__ == "__main__":
    main()
