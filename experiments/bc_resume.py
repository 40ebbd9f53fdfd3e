"""Does a BC run cut off in training resume to the result of an uninterrupted run? At full
scale, with a Table 1 cell's own command: runs it uninterrupted in one fresh run directory,
and in another kills it (SIGKILL) once its training checkpoint at ``--kill-at-step`` exists and
resumes it with ``--resume``; compares the two runs' per-seed scores and final losses, and
both with the committed record (computed by the commit in its ``commit`` field). Writes
``results/bc_resume.json``.

    python experiments/bc_resume.py --cell hopper-bc-w-e1-behaviour-h10 --kill-at-step 10000
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
from common import CELLS, RESULTS  # noqa: E402

from mboil_jax.util.io import atomic_write_json  # noqa: E402
from mboil_jax.util.provenance import device_name, git_commit  # noqa: E402


def cell_args(record: dict) -> list[str]:
    """The record's ``train`` flags, without its run directory."""
    argv = record["command"].split()[1:]
    i = argv.index("--run-dir")
    return argv[:i] + argv[i + 2:]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cell", default="hopper-bc-w-e1-behaviour-h10")
    ap.add_argument("--kill-at-step", type=int, default=10000)
    ap.add_argument("--out", default=os.path.join(RESULTS, "bc_resume.json"))
    args = ap.parse_args(argv)
    with open(os.path.join(CELLS, f"{args.cell}.json")) as f:
        record = json.load(f)
    if record["algo"] != "bc" or "batch" in record:
        sys.exit(f"error: {args.cell} is not a single-cell BC record")
    t0 = time.time()
    root = tempfile.mkdtemp(prefix="bc_resume_")
    base = [sys.executable, "-m", "mboil_jax.train", *cell_args(record)]

    def summary(run_dir):
        with open(os.path.join(run_dir, "summary.json")) as f:
            return json.load(f)

    whole_dir, cut_dir = os.path.join(root, "uninterrupted"), os.path.join(root, "resumed")
    p = subprocess.run(base + ["--run-dir", whole_dir], capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"error: the uninterrupted run failed: {p.stderr[-2000:]}")
    t_whole = time.time() - t0
    meta = os.path.join(cut_dir, "bc.training.json")
    proc = subprocess.Popen(base + ["--run-dir", cut_dir], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    while proc.poll() is None:
        if os.path.exists(meta) and json.load(open(meta))["step"] >= args.kill_at_step:
            break
        time.sleep(1)
    if proc.poll() is not None:
        sys.exit(f"error: the run ended before step {args.kill_at_step}: {proc.stderr.read()[-2000:]}")
    killed_at = json.load(open(meta))["step"]
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    p = subprocess.run(base + ["--run-dir", cut_dir, "--resume"], capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"error: the resumed run failed: {p.stderr[-2000:]}")
    whole, resumed = summary(whole_dir), summary(cut_dir)
    loss = lambda s: s["results"]["bc"]["final_train_loss"]  # noqa: E731
    out = {"cell": args.cell, "killed_at_step": killed_at, "steps": resumed["results"]["bc"]["steps"],
           "uninterrupted_scores": whole["scores"], "resumed_scores": resumed["scores"],
           "resumed_equals_uninterrupted": resumed["scores"] == whole["scores"] and loss(resumed) == loss(whole),
           "recorded_scores": record["scores"], "recorded_commit": record["commit"],
           "max_abs_score_difference_vs_record": max(abs(a - b) for a, b in zip(whole["scores"], record["scores"])),
           "max_abs_final_loss_difference_vs_record": max(abs(a - b) for a, b in zip(loss(whole), loss(record))),
           "means": {"uninterrupted": whole["mean"], "resumed": resumed["mean"], "recorded": record["mean"]},
           "uninterrupted_wall_s": round(t_whole, 1), "wall_s": round(time.time() - t0, 1),
           "command": "python experiments/bc_resume.py " + " ".join(argv if argv is not None else sys.argv[1:]),
           "commit": git_commit(), "device": device_name()}
    atomic_write_json(args.out, out)
    print(json.dumps({k: out[k] for k in ("cell", "killed_at_step", "resumed_equals_uninterrupted", "means",
                                          "max_abs_score_difference_vs_record", "wall_s")}))


if __name__ == "__main__":
    main()
