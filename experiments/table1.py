"""Table 1: BC (20 seeds), Adversarial IL, Algorithm 2 with behaviour w and n, for 1, 3,
10, 30 expert trajectories on hopper, halfcheetah, walker2d.

    python experiments/table1.py [--envs hopper] [--trajs 1 3] [--algos bc alg2_w] [--preset paper]

Writes experiments/results/table1.{json,md} (ours beside the paper's value) and
table1.png (score vs expert trajectories per task). Finished cells are skipped.
"""

from __future__ import annotations

import os

from common import Cell, ablations, before_after_penalty_fix, cell_result, execute, ours_vs_paper, paper_reference, parser, superseded_cells, write_results, stale_cells

from mboil_jax.method.variants import VARIANTS

COLUMNS = {"bc": ("bc", "w"), "advil": ("advil", "w"), "alg2_w": ("alg2", "w"), "alg2_n": ("alg2", "n")}
ENVS = ["hopper", "halfcheetah", "walker2d"]
TRAJS = [1, 3, 10, 30]


def cell_of(env: str, n: int, col: str, seeds: int = 3, bc_seeds: int = 20) -> Cell:
    """Table 1's cell for a task, trajectory count and column (BC with ``bc_seeds`` seeds)."""
    algo, beh = COLUMNS[col]
    return Cell(env, algo, beh, n, tuple(range(seeds if VARIANTS[algo].trains_policy else bc_seeds)))


def cells(envs=ENVS, trajs=TRAJS, algos=tuple(COLUMNS), seeds: int = 3, bc_seeds: int = 20) -> list[Cell]:
    """Every selected cell of Table 1."""
    return [cell_of(e, n, c, seeds, bc_seeds) for e in envs for n in trajs for c in algos]


def main():
    ap = parser(__doc__, "table1", ENVS, bc_seeds=True)
    ap.add_argument("--trajs", nargs="*", type=int, default=TRAJS)
    ap.add_argument("--algos", nargs="*", default=list(COLUMNS))
    args = ap.parse_args()
    ref = paper_reference()["table1"]
    rows, md = [], ["| env | expert trajs | " + " | ".join(f"{c} (ours)" + f" | {c} (paper)" for c in COLUMNS) + " |",
                    "|" + "---|" * (2 + 2 * len(COLUMNS))]
    partial = False

    execute(cells(args.envs, args.trajs, args.algos, args.seeds, args.bc_seeds), args)
    for env in ENVS:
        for n in TRAJS:
            row_cells = []
            for col in COLUMNS:
                cell = cell_of(env, n, col, args.seeds, args.bc_seeds)
                r, ok = cell_result(cell, args, env in args.envs and n in args.trajs and col in args.algos)
                r["column"] = col
                partial |= not ok
                rows.append(r)
                row_cells.append(ours_vs_paper(r, ref[env][str(n)][col]))
            md.append(f"| {env} | {n} | " + " | ".join(row_cells) + " |")
    md += headline(rows)
    checks = ordering_checks(rows, ref)
    md += orderings(rows, ref, checks)
    md += disagreements(rows, ref, checks)
    md += superseded_cells("cells_raw_penalty", "raw penalty lambda * U, lambda 1.0")
    every_cell = cells(seeds=args.seeds, bc_seeds=args.bc_seeds)
    md += before_after_penalty_fix({c.name for c in every_cell})[1]
    md += ablations()[1]
    md += stale_cells(every_cell)
    write_results("table1", rows, "\n".join(md) + "\n", partial)
    _plot(rows, ref)


ORDERINGS = (("alg2_w", "bc"), ("advil", "alg2_w"), ("alg2_w", "alg2_n"))
"""the paper's three orderings (first column above the second): alg2 w > bc, advil >= alg2 w,
alg2 w >= alg2 n"""


def ordering_checks(rows: list[dict], ref: dict) -> dict[tuple, str]:
    """``common.ordering_row`` of each of ``ORDERINGS`` per task and trajectory count, keyed
    (env, n, first, second): the paper's order against ours from the 95% seed-bootstrap interval
    of the difference ('tie' where it covers 0)."""
    from common import ordering_row

    by = {(r["env"], r["expert_trajs"], r["column"]): r for r in rows}
    return {(env, n, a, b): ordering_row("", by.get((env, n, a)), by.get((env, n, b)), ref[env][str(n)][a][0],
                                         ref[env][str(n)][b][0])
            for env in ENVS for n in TRAJS for a, b in ORDERINGS}


def orderings(rows: list[dict], ref: dict, checks: dict[tuple, str]) -> list[str]:
    """Per task and trajectory count, the paper's three orderings against ours (``checks``, from
    ``ordering_checks``), marked where the two rows' demonstrations differ."""
    from common import DETERMINISTIC_DEMOS_MARK, demos_differ

    by = {(r["env"], r["expert_trajs"], r["column"]): r for r in rows}
    out = ["", "Does ours reproduce the paper's ordering? (difference of means, 95% seed-bootstrap interval; "
           "'tie': the interval covers 0)", "", "| env | expert trajs | alg2 w > bc | advil > alg2 w | alg2 w > alg2 n |",
           "|---|---|---|---|---|"]
    for env in ENVS:
        for n in TRAJS:
            cells = [checks[(env, n, a, b)]
                     + (f" {DETERMINISTIC_DEMOS_MARK}" if demos_differ(by.get((env, n, a)), by.get((env, n, b))) else "")
                     for a, b in ORDERINGS]
            out.append(f"| {env} | {n} | " + " | ".join(cells) + " |")
    return out


BELOW_PAPER = 0.1
"""a cell is listed as below (above) the paper when its mean is this far or more below (above)
the paper's mean and outside the paper's reported spread (mean -+ std)"""


def disagreements(rows: list[dict], ref: dict, checks: dict[tuple, str] | None = None) -> list[str]:
    """Per task, the cells where ours and the paper part: the mean outside the paper's spread by
    ``BELOW_PAPER`` or more, or an ordering (``orderings``) that disagrees or ties where the paper
    orders; for each, what its record says (seeds, epochs, demonstrations, U / U_ref, fits, the BC
    beside it) and what its diagnose reports measured (``common.diagnose_facts``), or that it has
    none. The reasons are argued in experiments/README.md."""
    from common import diagnose_facts, outside_paper, record_facts, record_name

    checks = ordering_checks(rows, ref) if checks is None else checks
    by = {(r["env"], r["expert_trajs"], r["column"]): r for r in rows}
    out = ["", "## Where we disagree with the paper", "",
           f"Per task: cells whose mean lies {BELOW_PAPER} or more outside the paper's mean ± std, and orderings that "
           "disagree or tie where the paper orders; each with what its record and (where run: `gpu_run_all.sh` "
           "RUN_DIAGNOSE) its diagnose reports say. The reasons are argued in experiments/README.md, 'Where our "
           "numbers agree or disagree with the paper'.", ""]
    for env in ENVS:
        items = []
        for n in TRAJS:
            p = ref[env][str(n)]
            for col in COLUMNS:
                r = by.get((env, n, col))
                if not r or r.get("mean") is None:
                    continue
                if (what := outside_paper(r, *p[col], BELOW_PAPER)):
                    items.append((col, n, what))
            for a, b in ORDERINGS:
                row = checks[(env, n, a, b)]
                if row.endswith("disagrees") or ("tie (interval covers 0)" in row and "paper equal" not in row):
                    items.append((a, n, f"{a.replace('_', ' ')} vs {b.replace('_', ' ')}: {row}"))
        if not items:
            out += [f"* **{env}**: no cell outside the paper's spread, no ordering that disagrees.", ""]
            continue
        out.append(f"* **{env}**")
        for col, n, what in items:
            algo, beh = COLUMNS[col]
            r = by[(env, n, col)]
            cell = Cell(env, algo, beh, n, tuple(r["seeds"])) if r.get("seeds") else None
            facts = record_facts(cell) if cell else []
            diag = diagnose_facts(record_name(cell) if cell else f"{env}-{algo}-{beh}-e{n}-behaviour-h10")
            facts.append("diagnose: " + (diag or "not run for this cell"))
            pen = penalty_facts(env, r) if (algo, beh, n) == ("alg2", "w", 3) else None
            if pen:
                facts.append("penalty study: " + pen)
            drift = bc_drift_facts(env, n) if algo == "bc" else None
            if drift:
                facts.append("BC study: " + drift)
            out.append(f"  * {col.replace('_', ' ')}, {n} trajectories: {what}. " + "; ".join(facts) + ".")
        out.append("")
    return out


def penalty_facts(env: str, r: dict) -> str | None:
    """What ``penalty_error.py`` measured on the task's H = 10 cells (Table 1's alg2 w at 3
    trajectories is the tuned one), in words: per lambda, the mean over seeds of T_l's one-step
    error on the trained policy's own transitions, the BC's beside it, and the score (None where
    results/penalty_error_ENV.json does not exist or did not measure this record's policies)."""
    import numpy as np

    from common import measured_this_record, penalty_error_rows

    rows = [x for x in penalty_error_rows(env) if x.get("horizon", 10) == 10]
    own = lambda lam: r.get("penalty_coef") is not None and abs(float(r["penalty_coef"]) - lam) < 1e-9  # noqa: E731
    if not measured_this_record([x for x in rows if own(x["lambda"])], r):
        return None  # the study did not measure this record's policies (the cell was re-run since)
    parts = []
    for lam in sorted({x["lambda"] for x in rows}):
        rs = [x for x in rows if x["lambda"] == lam]
        parts.append(f"lambda {lam:g}{' (this cell)' if own(lam) else ''} {np.mean([x['policy']['error_mean'] for x in rs]):.3f} "
                     f"(BC {np.mean([x['bc']['error_mean'] for x in rs]):.3f}, score {np.mean([x['score'] for x in rs]):.2f})")
    return ("T_l's one-step error on the trained policy's own true-env transitions, mean over seeds: " + ", ".join(parts)
            + f" (penalty_error_{env}.md)")


def bc_drift_facts(env: str, n: int) -> str | None:
    """What ``bc_drift.py`` (and, where run, ``bc_demo_noise.py``) measured for BC on the task at
    ``n`` sampled-demonstration trajectories, in words: how many of BC's true-env episodes leave
    the demonstrations' states and when, and BC's action error against the expert's clean action
    on the demonstrations against late in its own episodes; BC's score on DART-noised
    demonstrations. Their own BC runs of the same setting, not this cell's seeds. None where
    neither measured the setting."""
    import numpy as np

    from common import RESULTS, load_record

    drift = load_record(os.path.join(RESULTS, "bc_drift.json")) or []
    rows = [x for x in drift if x["env"] == env and x["expert_trajs"] == n and x["expert_demos"] == "sampled"]
    parts = []
    for x in rows:
        left, err = x["left_support"], x["action_error"]
        late = max((k for k in err if k.startswith("bc_steps_")), key=lambda k: int(k.split("_")[-1].split("-")[0]))
        parts.append(f"{left['fraction']:.0%} of its episodes leave the demonstrations' states"
                     + (f" (median step {left['step_p50']:.0f})" if left.get("step_p50") is not None else "")
                     + f", action error against the expert {err['demonstrations']['p50']:.2f} on the demonstrations and "
                     f"{err[late]['p50']:.2f} at its steps {late.removeprefix('bc_steps_')} (medians; {len(x['seeds'])} seeds, "
                     "bc_drift.md)")
    noise = load_record(os.path.join(RESULTS, f"bc_demo_noise_{env}.json"))
    if noise and noise.get("trajs") == n:
        dart = [x for x in noise["rows"] if x["mode"] == "dart"]
        if dart:
            parts.append(f"on demonstrations with DART noise {noise['noise']:g} BC scores {np.mean(dart[0]['scores']):.2f} "
                         f"({len(dart[0]['scores'])} seeds, bc_demo_noise_{env}.md)")
    return "; ".join(parts) or None


GOAL_GAIN_AT_1 = 0.3
"""the issue's goal: alg2 w beats bc by at least this much normalised score at 1 trajectory"""


def headline(rows: list[dict]) -> list[str]:
    """Markdown lines answering "does alg2 w beat bc at 1, 3 and 10 expert trajectories on
    every task?" from the recorded cells: the difference of the means (bc over its 20 seeds)
    and the paired difference against the BC each alg2 run trains beside it (same seed, same
    expert trajectories), with how many (seed) pairs favour alg2."""
    import numpy as np

    from common import DETERMINISTIC_DEMOS_MARK, RAW_PENALTY_MARK, demos_differ, recorded, seed_bootstrap

    out = ["", "Does alg2 w beat bc? (difference of means against bc's 20 seeds; paired: against the BC "
           "trained beside each alg2 seed on the same trajectories)", "",
           "| env | expert trajs | alg2 w - bc (means) | paired gain, mean ± std | paired gain, 95% seed-bootstrap "
           "interval | pairs favouring alg2 |",
           "|---|---|---|---|---|---|"]
    by = {(r["env"], r["expert_trajs"], r["column"]): r for r in rows}
    for env in ["hopper", "halfcheetah", "walker2d"]:
        for n in TRAJS:
            a, b = by.get((env, n, "alg2_w")), by.get((env, n, "bc"))
            if not a or a["mean"] is None or not b or b["mean"] is None:
                out.append(f"| {env} | {n} | not run | not run | | |")
                continue
            rec = recorded(Cell(env, "alg2", "w", n, tuple(a["seeds"])))
            beside = (rec or {}).get("results", {}).get("bc", {}).get("scores")
            met = "met" if a["mean"] - b["mean"] >= GOAL_GAIN_AT_1 else "not met"
            mark = "" if n != 1 else f" (goal ≥ {GOAL_GAIN_AT_1}: {met})"
            if beside:
                g = np.asarray(a["scores"]) - np.asarray(beside)
                paired = f"{g.mean():+.2f} ± {g.std():.2f}"
                _, lo, hi = seed_bootstrap(g)
                interval = f"[{lo:+.2f}, {hi:+.2f}]"
                pairs = f"{int((g > 0).sum())} / {g.size}"
            else:
                paired, interval, pairs = "no BC beside it", "", ""
            dag = RAW_PENALTY_MARK if a.get("penalty_scale") == "none" else ""
            dag += DETERMINISTIC_DEMOS_MARK if demos_differ(a, b) else ""
            out.append(f"| {env} | {n} | {a['mean'] - b['mean']:+.2f}{dag}{mark} | {paired} | {interval} | {pairs} |")
    return out


def _plot(rows, ref):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from common import RESULTS

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.5))
    # one colour per algorithm on every panel (a panel without some algorithm keeps the others' colours)
    colour = {col: f"C{i}" for i, col in enumerate(COLUMNS)}
    for ax, env in zip(axes, ["hopper", "halfcheetah", "walker2d"]):
        for col in COLUMNS:
            pts = [(r["expert_trajs"], r["mean"], r["std"]) for r in rows if r["env"] == env and r["column"] == col
                   and r["mean"] is not None]
            if pts:
                x, m, s = zip(*sorted(pts))
                ax.errorbar(x, m, yerr=s, marker="o", capsize=3, label=col, color=colour[col])
            paper = [(n, *ref[env][str(n)][col]) for n in TRAJS]
            x, m, s = zip(*paper)
            ax.errorbar([v * 1.08 for v in x], m, yerr=s, marker="s", mfc="none", ls="--", capsize=2, alpha=0.6,
                        label=f"{col} (paper)", color=colour[col])
        ax.set_xscale("log")
        ax.set_xticks([1, 3, 10, 30], ["1", "3", "10", "30"])
        ax.set_title(env)
        ax.set_xlabel("expert trajectories")
        ax.set_ylabel("normalised score")
    axes[0].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(os.path.join(RESULTS, "table1.png"), dpi=100)


if __name__ == "__main__":
    main()
