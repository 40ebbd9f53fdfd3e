"""Table 3: BC vs Algorithm 2 with a model fitted on the 3 given expert trajectories only
(alg2_expert, rollouts from expert states) vs Algorithm 2 with behaviour w.

    python experiments/table3.py [--envs hopper] [--preset paper]

Writes experiments/results/table3.{json,md}. Finished cells are skipped (cells shared
with Table 1 are read from its run directories when --runs-root is the same).
"""

from __future__ import annotations


from common import (Cell, cell_result, execute, ordering_row, ours_vs_paper, paper_reference, parser, superseded_cells,
                    write_results, stale_cells)

from mboil_jax.method.variants import VARIANTS

COLUMNS = {"bc": ("bc", "w"), "alg2_expert": ("alg2_expert", "none"), "alg2_w": ("alg2", "w")}
ENVS = ["hopper", "halfcheetah", "walker2d"]
ORDERINGS = [("alg2_w", "alg2_expert"), ("alg2_expert", "bc"), ("alg2_w", "bc")]
"""the table's point: the behaviour data adds to what a model of the expert trajectories alone gives"""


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
    md += orderings(rows, ref) + disagreements(rows, ref, args.seeds, args.bc_seeds)
    md += superseded_cells("cells_underfit_model", "alg2_expert with a model fit of 300 gradient steps: "
                           "`--model-max-epochs 30` without a minimum of steps per epoch")
    md += stale_cells(cells(seeds=args.seeds, bc_seeds=args.bc_seeds))
    write_results("table3", rows, "\n".join(md) + "\n", partial)


def orderings(rows: list[dict], ref: dict) -> list[str]:
    """Per task, the paper's order of each pair in ``ORDERINGS`` against ours (difference of the
    means with its 95% seed-bootstrap interval, ``common.ordering_row``)."""
    by = {(r["env"], r["column"]): r for r in rows}
    out = ["", "Does ours reproduce the paper's ordering? (difference of means, 95% seed-bootstrap interval; "
           "'tie': the interval covers 0)", "",
           "| env | " + " | ".join(f"{a.replace('_', ' ')} > {b.replace('_', ' ')}" for a, b in ORDERINGS) + " |",
           "|" + "---|" * (1 + len(ORDERINGS))]
    for env in ENVS:
        out.append(f"| {env} | " + " | ".join(ordering_row("", by.get((env, a)), by.get((env, b)), ref[env][a][0],
                                                           ref[env][b][0]) for a, b in ORDERINGS) + " |")
    return out


def disagreements(rows: list[dict], ref: dict, seeds: int, bc_seeds: int) -> list[str]:
    """Per task, the columns whose mean lies ``table1.BELOW_PAPER`` or more outside the paper's
    mean ± std and the orderings that disagree or tie where the paper orders, each with what its
    record says (``common.record_facts``) and its diagnose reports (``common.diagnose_facts``)."""
    from common import diagnose_facts, outside_paper, record_facts, record_name, where_we_disagree
    from table1 import BELOW_PAPER

    by = {(r["env"], r["column"]): r for r in rows}
    by_env = {}
    for env in ENVS:
        items = []
        for col in COLUMNS:
            r, (pm, ps) = by.get((env, col)), ref[env][col]
            if (what := outside_paper(r, pm, ps, BELOW_PAPER)):
                items.append((col, what))
        for a, b in ORDERINGS:
            row = ordering_row("", by.get((env, a)), by.get((env, b)), ref[env][a][0], ref[env][b][0])
            if row.endswith("disagrees") or ("tie (interval covers 0)" in row and "paper equal" not in row):
                items.append((a, f"{a.replace('_', ' ')} > {b.replace('_', ' ')}: {row}"))
        by_env[env] = []
        for col, what in items:
            cell = cell_of(env, col, seeds, bc_seeds)
            facts = record_facts(cell) + ["diagnose: " + (diagnose_facts(record_name(cell)) or "not run for this cell")]
            by_env[env].append(f"{col.replace('_', ' ')}: {what}. " + "; ".join(facts) + ".")
    return where_we_disagree(f"columns whose mean lies {BELOW_PAPER} or more outside the paper's mean ± std, and "
                             "orderings that disagree or tie where the paper orders", by_env,
                             "no column outside the paper's spread, no ordering that disagrees.")


if __name__ == "__main__":
    main()
