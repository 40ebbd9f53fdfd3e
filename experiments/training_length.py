"""Is 1000 epochs enough? The evaluation curves of Table 1's recorded cells, read back.

Every adversarial cell record (``experiments/results/cells/<env>-<algo>-<behaviour>-e<n>-
behaviour-h10.json``, and the replaced ones in ``cells_stale/``) keeps, per seed, the score of the
evaluations run during training (records written before 2026-12-21 the last five only: every 100
epochs from 600 in the runs with ``--chunk-epochs 100``, every 50 from 800 in those with the paper
preset's 50; later records the whole curve; each over the episodes its command's
``--eval-episodes`` gives, else the trainer's default). For each record this reports, over its
last five evaluations, the per-seed least-squares slope of score against epoch (in score per
1000 epochs) and the late gain (mean of the last two evaluations minus the first two), and, when
the record ran past 1000 epochs and kept its evaluation at 1000, the gain from epoch 1000 to the
end (last two evaluations minus the two ending at 1000); each as a mean over seeds with its
seed-bootstrap 95% interval. A task counts as flat at 1000 epochs when no record ending at 1000
has a slope interval entirely above zero and no longer record's gain from 1000 has one; otherwise
the tables need 2000 epochs there (the paper's length). Records ending at 2000 whose slope
interval lies above zero are listed as still rising at the paper's length.

    python experiments/training_length.py [--cells experiments/results/cells experiments/results/cells_stale]

Writes experiments/results/training_length.{md,json}. Reads records only: no training.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from common import CELLS, RESULTS, seed_bootstrap  # noqa: E402

WINDOW = 5  # the last evaluations the end-of-training slope is fitted over

from mboil_jax.run.config import TrainConfig  # noqa: E402

NAME = re.compile(r"^(?P<env>[a-z0-9]+)-(?P<algo>[a-z0-9_]+)-(?P<beh>[a-z]+)-e(?P<n>\d+)-behaviour-h10\.json$")


def eval_episodes(command: str) -> int:
    """The episodes of each training-time evaluation: the command's ``--eval-episodes``, else the
    trainer's default (``TrainConfig.eval_episodes``; no preset sets it)."""
    m = re.search(r"--eval-episodes (\d+)", command)
    if m:
        return int(m.group(1))
    return TrainConfig.eval_episodes


def cell_curve(path: str, source: str = "current") -> dict | None:
    """One record's training-time evaluations: epochs ``[E]``, scores ``[E, seeds]``, or None
    when the record has no evaluations (BC). ``source`` says which folder it came from."""
    m = NAME.match(os.path.basename(path))
    if not m:
        return None
    with open(path) as f:
        rec = json.load(f)
    res = rec.get("results", {}).get(rec.get("algo"), {})
    evals = res.get("evals")
    if not evals or len(evals) < 3:
        return None
    epochs = np.array([e["epoch"] for e in evals], float)
    scores = np.array([e["scores"] for e in evals], float)
    if scores.ndim != 2 or not np.all(np.isfinite(scores)):
        raise ValueError(f"{path}: results.{rec['algo']}.evals[*].scores: expected one finite score per seed "
                         f"at every evaluation, got shape {scores.shape}")
    return {"file": os.path.relpath(path, RESULTS), "env": m["env"], "algo": m["algo"], "behaviour": m["beh"],
            "expert_trajs": int(m["n"]), "epochs": epochs.tolist(), "scores": scores.tolist(),
            "final": res.get("scores"), "epochs_total": rec.get("epochs"), "device": rec.get("device"),
            "commit": rec.get("commit"), "eval_episodes": eval_episodes(rec.get("command", "")), "source": source}


def trend(c: dict) -> dict:
    """Over the last ``WINDOW`` evaluations: per-seed slope (score per 1000 epochs) and late gain;
    and the gain from epoch 1000 to the end where the record kept that evaluation and ran on;
    each with a seed-bootstrap interval."""
    x, s = np.asarray(c["epochs"])[-WINDOW:], np.asarray(c["scores"])[-WINDOW:]  # [W], [W, seeds]
    xc = x - x.mean()
    slopes = 1000.0 * (xc @ (s - s.mean(0))) / (xc @ xc)  # [seeds]
    gain = s[-2:].mean(0) - s[:2].mean(0)
    full_x, full_s = np.asarray(c["epochs"]), np.asarray(c["scores"])
    at = np.flatnonzero(full_x == 1000)
    from_1000 = None
    if at.size and at[0] >= 1 and full_x[-1] > 1000:
        i = int(at[0])
        from_1000 = seed_bootstrap(full_s[-2:].mean(0) - full_s[i - 1:i + 1].mean(0))
    return {"slope": seed_bootstrap(slopes), "gain": seed_bootstrap(gain), "gain_from_1000": from_1000,
            "window": [int(x[0]), int(x[-1])], "curve": s.mean(1).round(4).tolist(), "seeds": int(s.shape[1])}


def name(r: dict) -> str:
    return f"{r['algo']} {r['behaviour']} e{r['expert_trajs']}" + (" (replaced record)" if r["source"] != "current" else "")


def verdicts(rows: list[dict]) -> dict:
    out = {}
    for env in sorted({r["env"] for r in rows}):
        mine = [r for r in rows if r["env"] == env]
        at_1000 = [r for r in mine if r["window"][1] == 1000 and r["slope"][1] > 0]
        after_1000 = [r for r in mine if r["gain_from_1000"] and r["gain_from_1000"][1] > 0]
        at_2000 = [r for r in mine if r["window"][1] >= 2000 and r["slope"][1] > 0]
        out[env] = {"flat_at_1000": not (at_1000 or after_1000),
                    "rising_cells": [name(r) for r in at_1000] + [name(r) + " (gain from 1000)" for r in after_1000],
                    "rising_at_2000": [name(r) for r in at_2000],
                    "records_at_1000": sum(r["window"][1] == 1000 or r["gain_from_1000"] is not None for r in mine),
                    "records_at_2000": sum(r["window"][1] >= 2000 for r in mine)}
    return out


def markdown(rows: list[dict], verdict: dict, prov: dict) -> str:
    lines = ["# Training length: are the evaluation curves flat at 1000 epochs?", "",
             "Per record: the mean score over seeds at each of its last five training-time evaluations, the "
             "least-squares slope of each seed's scores against epoch over them (score per 1000 epochs), the "
             "late gain (last two evaluations minus the first two) and, for a record that ran past 1000 epochs "
             "and kept its whole curve, the gain from epoch 1000 to the end; mean over seeds [seed-bootstrap "
             "95% interval]. A task is flat at 1000 epochs when no record ending at 1000 has a slope interval "
             "above zero and no longer record's gain from 1000 has one. 'replaced' records are the cell's "
             "earlier records in `cells_stale/` (other settings, see its reasons.json), kept as evidence of "
             "the curve at their length.", "",
             "| cell | record | epochs evaluated | eval episodes | seeds | mean score per evaluation | slope / 1000 epochs "
             "| late gain | gain from epoch 1000 |",
             "|---|---|---|---|---|---|---|---|---|"]
    fmt = lambda t: f"{t[0]:+.3f} [{t[1]:+.3f}, {t[2]:+.3f}]"  # noqa: E731
    for r in rows:
        ep = f"{r['window'][0]}-{r['window'][1]}"
        g = fmt(r["gain_from_1000"]) if r["gain_from_1000"] else "-"
        lines.append(f"| {r['env']} {r['algo']} {r['behaviour']} e{r['expert_trajs']} | {r['source']} | {ep} | "
                     f"{r['eval_episodes']} | {r['seeds']} | {' '.join(f'{v:.3f}' for v in r['curve'])} | "
                     f"{fmt(r['slope'])} | {fmt(r['gain'])} | {g} |")
    lines += ["", "## Verdict", ""]
    for env, v in verdict.items():
        at_1000 = ("no record evaluated at 1000 epochs" if not v["records_at_1000"] else
                   "not shown to rise at 1000 epochs (every slope interval contains or lies below zero)"
                   if v["flat_at_1000"] else "still rising at 1000 epochs in " + ", ".join(v["rising_cells"]))
        at_2000 = ("" if not v["records_at_2000"] else "; at 2000 epochs " +
                   ("still rising in " + ", ".join(v["rising_at_2000"]) if v["rising_at_2000"] else
                    "not shown to rise"))
        lines.append(f"* {env}: {at_1000}{at_2000}")
    flat = all(v["flat_at_1000"] for v in verdict.values())
    lines += ["", "1000 epochs flat on every task: " + ("yes: the tables may stay at 1000 epochs." if flat else
              "no: the tables need 2000 epochs (the paper's length).")]
    devices = sorted({r["device"] for r in rows if r["device"]})
    lines += ["", f"Records from: {', '.join(devices)} (commits {', '.join(sorted({str(r['commit']) for r in rows}))}).",
              f"Command: `{prov['command']}`, commit {prov['commit']}, {prov['device']}, {prov['wall_s']} s."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cells", nargs="+", default=[CELLS, os.path.join(RESULTS, "cells_stale")],
                    help="folders of cell records; the first holds the current ones, the others replaced ones")
    ap.add_argument("--out", default=os.path.join(RESULTS, "training_length"), help="output path without extension")
    args = ap.parse_args(argv)
    t0 = time.time()
    found = [(p, "current" if i == 0 else "replaced") for i, folder in enumerate(args.cells)
             for p in sorted(glob.glob(os.path.join(folder, "*.json")))]
    curves = [c for c in (cell_curve(p, src) for p, src in found) if c]
    if not curves:
        raise SystemExit(f"{' '.join(args.cells)}: no cell record with training-time evaluations")
    rows = [{**c, **trend(c)} for c in curves]
    verdict = verdicts(rows)
    from mboil_jax.util.io import atomic_write_json, atomic_write_text
    from mboil_jax.util.provenance import record

    prov = record(t0, "python experiments/training_length.py")
    atomic_write_json(args.out + ".json", {"cells": rows, "verdict": verdict, **prov})
    atomic_write_text(args.out + ".md", markdown(rows, verdict, prov))
    for env, v in verdict.items():
        print(env, "flat at 1000" if v["flat_at_1000"] else "rising at 1000: " + ", ".join(v["rising_cells"]),
              "| rising at 2000: " + (", ".join(v["rising_at_2000"]) or "none"))


if __name__ == "__main__":
    main()
