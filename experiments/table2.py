"""Table 2: Algorithm 2 (behaviour w, 3 expert trajectories) with rollouts started from
d0 (initial), expert, behaviour or arbitrary states, on the three tasks.

    python experiments/table2.py [--envs hopper] [--starts initial behaviour] [--preset paper]

Writes experiments/results/table2.{json,md}. Finished cells are skipped.
"""

from __future__ import annotations


from common import Cell, cell_result, execute, ordering_row, ours_vs_paper, paper_reference, parser, write_results, stale_cells

STARTS = ["initial", "expert", "behaviour", "arbitrary"]
ENVS = ["hopper", "halfcheetah", "walker2d"]


def cells(envs=ENVS, starts=STARTS, seeds: int = 3) -> list[Cell]:
    """Every selected cell of Table 2 (alg2 w, 3 trajectories, per start-state mode)."""
    return [Cell(e, "alg2", "w", 3, tuple(range(seeds)), start_states=s) for e in envs for s in starts]


def main():
    ap = parser(__doc__, "table2", ENVS)
    ap.add_argument("--starts", nargs="*", default=STARTS)
    args = ap.parse_args()
    ref = paper_reference()["table2_start_states_alg2_w_3traj"]
    md = ["| env | " + " | ".join(f"{s} (ours) | {s} (paper)" for s in STARTS) + " |", "|" + "---|" * (1 + 2 * len(STARTS))]
    rows, partial = [], False
    execute(cells(args.envs, args.starts, args.seeds), args)
    for env in ENVS:
        row_cells = []
        for start in STARTS:
            cell = cells([env], [start], args.seeds)[0]
            r, ok = cell_result(cell, args, env in args.envs and start in args.starts)
            partial |= not ok
            rows.append(r)
            row_cells.append(ours_vs_paper(r, ref[env][start]))
        md.append(f"| {env} | " + " | ".join(row_cells) + " |")
    by = {(r["env"], r["start_states"]): r for r in rows}
    md += ["", "Does ours reproduce the paper's ordering, behaviour starts above each other mode? (difference of "
           "means, 95% seed-bootstrap interval; 'tie': the interval covers 0)", "",
           "| env | " + " | ".join(f"behaviour > {s}" for s in STARTS if s != "behaviour") + " |",
           "|---|" + "---|" * (len(STARTS) - 1)]
    for env in ENVS:
        md.append(f"| {env} | " + " | ".join(
            ordering_row("", by.get((env, "behaviour")), by.get((env, s)), ref[env]["behaviour"][0],
                         ref[env][s][0]) for s in STARTS if s != "behaviour") + " |")
    md += stale_cells(cells(seeds=args.seeds))
    write_results("table2", rows, "\n".join(md) + "\n", partial)


if __name__ == "__main__":
    main()
