"""Where the expert goes, how uncertain is T_l? Per behaviour dataset, per sample.

The penalty lambda * U / U_ref is tuned on the ``w`` data (``select_penalty.py lambda``) and the
tables apply each task's lambda to its ``n`` cells too. On the random-policy data ``n`` the
expert's states lie far from what T_l was trained on: if U ranks the model's error there as it
does elsewhere, U on the expert's transitions is many times U on the behaviour data, the penalty
pays the policy to stay away from exactly the states the discriminator rewards, and a lambda
chosen on ``w`` (where the two agree) is not the ``n`` cells' lambda.

For every Table 1 alg2 cell with a diagnose report (``results/diagnose/<cell>/uncertainty.json``,
else the report of the policy it replaced in ``results/cells_stale/diagnose/``: the held-out
sets below do not depend on the policy, only on T_l: the cell's own for its first seed where
the report was made from the run directory, else refitted by the cell's procedure), this gives from the report's per-sample sets: U's median on
held-out expert transitions over its median on held-out behaviour transitions (the ratio the
penalty sees there, in units of on-data uncertainty), the same ratio of the true one-step
error (does U's ratio measure a real error?), Spearman(U, error) within the expert set, the
per-step penalty on expert states at the cell's lambda (lambda times the U ratio; the
discriminator's score is sigmoid(f), in (0, 1)), on the trained policy's own true-env
transitions U's ratio and the true error's mean / p90 for every policy a report measured (the
cell's and the one it replaced, each with its lambda: does the penalty keep the policy where
T_l is right?), and the paired score change the cell's lambda change made (``results/lambda_change.json`` / ``lambda_change_n.json``).

    python experiments/expert_uncertainty.py

Writes experiments/results/expert_uncertainty.{json,md}. Reads reports only: no training.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))

from common import (RESULTS, STALE_FOLDER, committed_policy, load_record, measured_this_policy,  # noqa: E402
                    record_lambda, recorded)

DIAGNOSE_DIRS = (("diagnose", "cell's policy"), (os.path.join("cells_stale", "diagnose"), "replaced policy"))
LAMBDA_CHANGE = ("lambda_change.json", "lambda_change_n.json")


def find_reports(names: list[str]) -> list[tuple[dict, str, float | None]]:
    """Every uncertainty report under ``names`` (the record the table reads, then the cell's own
    name) in ``DIAGNOSE_DIRS``, each with which policy it measured ("cell's policy": the policy
    file of the record the table reads; else "replaced policy") and that policy's lambda where its
    record is at hand; the first is the one the held-out sets are read from."""
    out = []
    for name in names:
        for folder, which in DIAGNOSE_DIRS:
            rep = load_record(os.path.join(RESULTS, folder, name, "uncertainty.json"))
            if rep is None:
                continue
            lam = None
            if which == "cell's policy" and measured_this_policy(rep, name):
                own = load_record(os.path.join(RESULTS, "cells", f"{name}.json"))
                lam = (record_lambda(own) or (None, None))[1] if own else None
                which = "cell's policy" if name == names[0] else "replaced policy"
            else:
                which = "replaced policy"
                lam = set_aside_lambda(rep, name)
            out.append((rep, which, lam))
    return out


def set_aside_lambda(report: dict, name: str) -> float | None:
    """The lambda of the policy a report of a replaced run measured, where that is known for sure:
    the report names the policy's sha256 and the set-aside record ``results/cells_stale/<name>.json``
    was committed with a policy file of that sha (``common.committed_policy``); else None."""
    sha = (report.get("source") or {}).get("policy_sha256")
    path = os.path.join(RESULTS, STALE_FOLDER, f"{name}.json")
    if sha is None or not os.path.exists(path):
        return None
    with open(path, "rb") as f:
        raw = f.read()
    policy = committed_policy(name, raw)
    if policy is None or hashlib.sha256(policy).hexdigest() != sha:
        return None
    return (record_lambda(json.loads(raw)) or (None, None))[1]


def lambda_changes() -> dict:
    """{record name: the lambda_change row} over both files."""
    out = {}
    for f in LAMBDA_CHANGE:
        for r in (load_record(os.path.join(RESULTS, f)) or {}).get("rows", []):
            out[r["record_after"]] = r
    return out


def ratios(rep: dict, estimator: str) -> dict:
    """U and true one-step error medians on held-out expert / behaviour transitions, their ratios,
    Spearman(U, error) on the expert set, and U's ratio on BC's own true-env transitions."""
    sets, pols = rep["sets"], rep.get("policies", {})  # held-out sets: independent of the policy
    u = lambda d: d["u"][estimator]["p50"]  # noqa: E731
    err = lambda d: d["error"]["p50"]  # noqa: E731
    exp, beh = sets["expert_heldout"], sets["behaviour_heldout"]
    out = {"u_expert": u(exp), "u_behaviour": u(beh), "u_ratio": u(exp) / u(beh),
           "error_expert": err(exp), "error_behaviour": err(beh), "error_ratio": err(exp) / err(beh),
           "spearman_expert": exp["u"][estimator].get("spearman"), "n_expert": exp["u"][estimator].get("n")}
    if "bc" in pols:
        out["u_bc_ratio"] = u(pols["bc"]) / u(beh)
    return out


def policy_stats(rep: dict, estimator: str) -> dict | None:
    """On the trained policy's own true-env transitions: U's median over its median on held-out
    behaviour transitions, and the true one-step error's mean and p90 (state units); None where
    the report measured no trained policy."""
    pols, beh = rep.get("policies", {}), rep["sets"]["behaviour_heldout"]
    trained = next((k for k in pols if k not in ("bc", "random")), None)
    if trained is None:
        return None
    p = pols[trained]
    return {"u_ratio": p["u"][estimator]["p50"] / beh["u"][estimator]["p50"], "error_mean": p["error"]["mean"],
            "error_p90": p["error"]["p90"], "transitions": p.get("transitions")}


def rows() -> list[dict]:
    import table1

    changes, out = lambda_changes(), []
    for env in table1.ENVS:
        for beh in ("w", "n"):
            for n in table1.TRAJS:
                cell = table1.cell_of(env, n, f"alg2_{beh}")
                rec = recorded(cell)
                name = (rec or {}).get("record_of") or cell.name
                reports = find_reports(list(dict.fromkeys([name, cell.name])))
                if not reports or "expert_heldout" not in reports[0][0].get("sets", {}):
                    continue
                rep, which, _ = reports[0]
                est = rep.get("default_estimator", "aleatoric")
                lam = record_lambda(rec) if rec else None
                coef = lam[1] if lam else None
                r = {"env": env, "behaviour": beh, "expert_trajs": n, "cell": name, "estimator": est,
                     "report": which, "lambda": coef, **ratios(rep, est)}
                r["penalty_on_expert_states"] = None if coef is None else coef * r["u_ratio"]
                ch = changes.get(name)
                if ch:
                    r.update(lambda_change=f"{ch['lambda_before']:g} -> {ch['lambda_after']:g}",
                             paired_diff=ch["paired_diff"]["mean"], seeds_up=ch["paired_diff"]["seeds_up"],
                             seeds=len(ch["paired_diff"]["per_seed"]))
                r["policies"] = []
                for prep, pwhich, plam in reports:
                    stats = policy_stats(prep, est)
                    if stats is None:
                        continue
                    if plam is None and pwhich == "replaced policy" and ch and coef is not None \
                            and abs(coef - ch["lambda_after"]) < 1e-9:  # the record in place is the change's
                        plam = ch["lambda_before"]
                    r["policies"].append({"report": pwhich, "lambda": plam, **stats})
                out.append(r)
    return out


def by_behaviour(rs: list[dict]) -> dict:
    """Per task and behaviour: the median over sizes of U's and the error's expert ratio."""
    out = {}
    for r in rs:
        out.setdefault(f"{r['env']}/{r['behaviour']}", []).append(r)
    return {k: {"sizes": [r["expert_trajs"] for r in v], "u_ratio_median": float(np.median([r["u_ratio"] for r in v])),
                "error_ratio_median": float(np.median([r["error_ratio"] for r in v]))} for k, v in out.items()}


def markdown(rs: list[dict], summary: dict, prov: dict) -> str:
    f = lambda v, p=2: "-" if v is None else f"{v:.{p}f}"  # noqa: E731
    lines = ["# Where the expert goes, how uncertain is T_l?", "",
             "Per Table 1 alg2 cell with a diagnose report (T_l refitted by the cell's procedure for its first seed, "
             "2000 held-out transitions a set or more): medians of U and of the true one-step error on held-out expert "
             "transitions over their medians on held-out behaviour transitions; Spearman(U, error) within the expert "
             "set; the per-step penalty on expert states at the cell's lambda (lambda x U ratio, in the reward's "
             "units: the discriminator's score sigmoid(f) lies in (0, 1)); on the trained policy's own true-env "
             "transitions (256 behaviour starts, 25 steps), U's median over the held-out behaviour median and the "
             "true error's mean / p90, for each policy a report measured (the cell's and the one it replaced, with "
             "their lambdas); U's ratio on BC's; and the score change the cell's lambda change made (paired over "
             "seeds, `lambda_change*.md`).", "",
             "| task | data | expert trajs | U expert / behaviour | error expert / behaviour | Spearman(U, error) on expert | "
             "lambda | penalty per step on expert states | policy's own transitions: U / behaviour, error mean / p90 | "
             "U bc / behaviour | "
             "lambda change: paired score change |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rs:
        pol = "; ".join(f"{p['u_ratio']:.2f}, {p['error_mean']:.4f} / {p['error_p90']:.4f}"
                        + ("" if p["lambda"] is None else f" (lambda {p['lambda']:g})") for p in r["policies"]) or "-"
        chg = "-" if "paired_diff" not in r else f"{r['lambda_change']}: {r['paired_diff']:+.3f} ({r['seeds_up']} / {r['seeds']} up)"
        lines.append(f"| {r['env']} | {r['behaviour']} | {r['expert_trajs']} | {f(r['u_ratio'])} | {f(r['error_ratio'])} | "
                     f"{f(r['spearman_expert'])} | {'-' if r['lambda'] is None else format(r['lambda'], 'g')} | "
                     f"{f(r['penalty_on_expert_states'], 3)} | {pol} | {f(r.get('u_bc_ratio'))} | {chg} |")
    lines += ["", "Per task and data (median over the sizes with a report):", ""]
    for k, v in sorted(summary.items()):
        lines.append(f"* {k}: U expert / behaviour {v['u_ratio_median']:.2f}, error expert / behaviour "
                     f"{v['error_ratio_median']:.2f} (sizes {v['sizes']})")
    lines += ["", f"Command: `{prov['command']}`, commit {prov['commit']}, {prov['device']}, {prov['wall_s']} s."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=os.path.join(RESULTS, "expert_uncertainty"), help="output path without extension")
    args = ap.parse_args(argv)
    t0 = time.time()
    rs = rows()
    if not rs:
        raise SystemExit("no Table 1 alg2 cell has a diagnose report with held-out expert transitions")
    summary = by_behaviour(rs)
    from mboil_jax.util.io import atomic_write_json, atomic_write_text
    from mboil_jax.util.provenance import record

    prov = record(t0, "python experiments/expert_uncertainty.py")
    out = {"rows": rs, "by_task_and_data": summary, **prov}
    atomic_write_json(args.out + ".json", out)
    atomic_write_text(args.out + ".md", markdown(rs, summary, prov))
    return out


if __name__ == "__main__":
    main()
