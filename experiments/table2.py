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
    md += disagreements(by, ref, args.seeds)
    md += stale_cells(cells(seeds=args.seeds))
    write_results("table2", rows, "\n".join(md) + "\n", partial)


def coverage_facts(env: str, start: str) -> str | None:
    """What ``start_coverage.py`` measured for the task's ``start`` mode, in words (None where
    results/start_coverage.json has no row for the task)."""
    import json
    import os

    from common import RESULTS

    path = os.path.join(RESULTS, "start_coverage.json")
    rows = json.load(open(path)) if os.path.exists(path) else []
    r = next((x for x in rows if x["env"] == env), None)
    if r is None or start not in r["modes"]:
        return None
    m, b = r["modes"][start], r["modes"]["behaviour"]
    left = f", {m['left_fraction']:.0%} of episodes leave it (median step {m['left_step_p50']:.0f})" \
        if m["left_step_p50"] is not None else ", no episode leaves it"
    return (f"its episodes spend {m['covered_fraction_p50']:.0%} of their steps (median) {m['covered_means']}{left}, "
            f"behaviour starts' {b['covered_fraction_p50']:.0%}; rho(covered fraction, score) over the task's episodes "
            f"{r['spearman_covered_vs_score']:.2f} (start_coverage.md)")


def disagreements(by: dict, ref: dict, seeds: int) -> list[str]:
    """Per task, the start modes whose mean lies ``table1.BELOW_PAPER`` or more outside the
    paper's mean ± std and the orderings (behaviour above each other mode) that disagree or tie,
    each with what its record (``common.record_facts``) and its diagnose reports say."""
    from common import diagnose_facts, outside_paper, record_facts, record_name, where_we_disagree
    from table1 import BELOW_PAPER

    by_env = {}
    for env in ENVS:
        items = []
        for start in STARTS:
            r, (pm, ps) = by.get((env, start)), ref[env][start]
            if (what := outside_paper(r, pm, ps, BELOW_PAPER)):
                items.append((start, what))
            if start != "behaviour":
                row = ordering_row("", by.get((env, "behaviour")), r, ref[env]["behaviour"][0], pm)
                if row.endswith("disagrees") or "tie (interval covers 0)" in row:
                    items.append((start, f"behaviour > {start}: {row}"))
        lines = []
        for start, what in items:
            cell = cells([env], [start], seeds)[0]
            facts = record_facts(cell) + ["diagnose: " + (diagnose_facts(record_name(cell)) or "not run for this cell"),
                                          "coverage: " + (coverage_facts(env, start) or "not measured")]
            lines.append(f"{start} starts: {what}. " + "; ".join(facts) + ".")
        by_env[env] = lines
    return where_we_disagree(f"start modes whose mean lies {BELOW_PAPER} or more outside the paper's mean ± std, and "
                             "orderings that disagree or tie", by_env,
                             "no mode outside the paper's spread, no ordering that disagrees.")


if __name__ == "__main__":
    main()
