"""Is 1000 epochs enough? The evaluation curves of Table 1's recorded cells, read back.

Every adversarial cell record (``experiments/results/cells/<env>-<algo>-<behaviour>-e<n>-
behaviour-h10.json``) keeps, per seed, the score of the evaluations run during training
(the last five: every 100 epochs from 600 in the runs with ``--chunk-epochs 100``, every 50 from
800 in those with the paper preset's 50; each over the episodes its command's ``--eval-episodes``
gives, else the trainer's default). For each cell this reports the per-seed least-squares slope of score against epoch
over those evaluations (in score per 1000 epochs) and the late gain (mean of the last two
evaluations minus the first two), each as a mean over seeds with its seed-bootstrap 95%
interval. A task counts as flat at 1000 epochs when no cell of it has a slope interval
entirely above zero; otherwise the tables need 2000 epochs there (the paper's length).

    python experiments/training_length.py [--cells experiments/results/cells]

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

from mboil_jax.run.config import TrainConfig  # noqa: E402

NAME = re.compile(r"^(?P<env>[a-z0-9]+)-(?P<algo>[a-z0-9_]+)-(?P<beh>[a-z]+)-e(?P<n>\d+)-behaviour-h10\.json$")


def eval_episodes(command: str) -> int:
    """The episodes of each training-time evaluation: the command's ``--eval-episodes``, else the
    trainer's default (``TrainConfig.eval_episodes``; no preset sets it)."""
    m = re.search(r"--eval-episodes (\d+)", command)
    if m:
        return int(m.group(1))
    return TrainConfig.eval_episodes


def cell_curve(path: str) -> dict | None:
    """One record's training-time evaluations: epochs ``[E]``, scores ``[E, seeds]``, or None
    when the record has no evaluations (BC)."""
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
            "commit": rec.get("commit"), "eval_episodes": eval_episodes(rec.get("command", ""))}


def trend(c: dict) -> dict:
    """Per-seed slope (score per 1000 epochs) and late gain, each with a seed-bootstrap interval."""
    x, s = np.asarray(c["epochs"]), np.asarray(c["scores"])  # [E], [E, seeds]
    xc = x - x.mean()
    slopes = 1000.0 * (xc @ (s - s.mean(0))) / (xc @ xc)  # [seeds]
    gain = s[-2:].mean(0) - s[:2].mean(0)
    return {"slope": seed_bootstrap(slopes), "gain": seed_bootstrap(gain),
            "curve": s.mean(1).round(4).tolist(), "seeds": int(s.shape[1])}


def verdicts(rows: list[dict]) -> dict:
    out = {}
    for env in sorted({r["env"] for r in rows}):
        rising = [r for r in rows if r["env"] == env and r["slope"][1] > 0]
        out[env] = {"flat_at_1000": not rising,
                    "rising_cells": [f"{r['algo']} {r['behaviour']} e{r['expert_trajs']}" for r in rising]}
    return out


def markdown(rows: list[dict], verdict: dict, prov: dict) -> str:
    lines = ["# Training length: are the evaluation curves flat at 1000 epochs?", "",
             "Per cell: the mean score over seeds at each training-time evaluation, the least-squares slope "
             "of each seed's scores against epoch (score per 1000 epochs) and the late gain (last two "
             "evaluations minus the first two), mean over seeds [seed-bootstrap 95% interval]. A task is "
             "flat at 1000 epochs when no cell's slope interval lies above zero.", "",
             "| cell | epochs evaluated | eval episodes | seeds | mean score per evaluation | slope / 1000 epochs | late gain |",
             "|---|---|---|---|---|---|---|"]
    fmt = lambda t: f"{t[0]:+.3f} [{t[1]:+.3f}, {t[2]:+.3f}]"  # noqa: E731
    for r in rows:
        ep = f"{int(r['epochs'][0])}-{int(r['epochs'][-1])}"
        lines.append(f"| {r['env']} {r['algo']} {r['behaviour']} e{r['expert_trajs']} | {ep} | {r['eval_episodes']} | "
                     f"{r['seeds']} | {' '.join(f'{v:.3f}' for v in r['curve'])} | {fmt(r['slope'])} | {fmt(r['gain'])} |")
    lines += ["", "## Verdict", ""]
    for env, v in verdict.items():
        lines.append(f"* {env}: " + ("not shown to rise over the last evaluations (every cell's slope interval contains or lies "
                                      "below zero)" if v["flat_at_1000"]
                                     else "still rising at 1000 epochs in " + ", ".join(v["rising_cells"])))
    flat = all(v["flat_at_1000"] for v in verdict.values())
    lines += ["", "1000 epochs flat on every task: " + ("yes: the tables may stay at 1000 epochs." if flat else
              "no: the tables need 2000 epochs (the paper's length).")]
    devices = sorted({r["device"] for r in rows if r["device"]})
    lines += ["", f"Records from: {', '.join(devices)} (commits {', '.join(sorted({str(r['commit']) for r in rows}))}).",
              f"Command: `{prov['command']}`, commit {prov['commit']}, {prov['device']}, {prov['wall_s']} s."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cells", default=CELLS, help="folder of cell records")
    ap.add_argument("--out", default=os.path.join(RESULTS, "training_length"), help="output path without extension")
    args = ap.parse_args(argv)
    t0 = time.time()
    curves = [c for c in (cell_curve(p) for p in sorted(glob.glob(os.path.join(args.cells, "*.json")))) if c]
    if not curves:
        raise SystemExit(f"{args.cells}: no cell record with training-time evaluations")
    rows = [{**c, **trend(c)} for c in curves]
    verdict = verdicts(rows)
    from mboil_jax.util.io import atomic_write_json, atomic_write_text
    from mboil_jax.util.provenance import record

    prov = record(t0, "python experiments/training_length.py")
    atomic_write_json(args.out + ".json", {"cells": rows, "verdict": verdict, **prov})
    atomic_write_text(args.out + ".md", markdown(rows, verdict, prov))
    for env, v in verdict.items():
        print(env, "flat" if v["flat_at_1000"] else "rising: " + ", ".join(v["rising_cells"]))


if __name__ == "__main__":
    main()
