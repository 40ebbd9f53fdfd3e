"""Does a BC run cut off in training resume to the recorded result? At full scale, against a
Table 1 cell: runs the cell's own command in a fresh run directory, kills it (SIGKILL) once
its training checkpoint at ``--kill-at-step`` exists, resumes with ``--resume``, and compares
the per-seed scores with the committed record. Writes ``results/bc_resume.json``.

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
    run_dir = os.path.join(tempfile.mkdtemp(prefix="bc_resume_"), "run")
    cmd = [sys.executable, "-m", "mboil_jax.train", *cell_args(record), "--run-dir", run_dir]
    meta = os.path.join(run_dir, "bc.training.json")
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    while proc.poll() is None:
        if os.path.exists(meta) and json.load(open(meta))["step"] >= args.kill_at_step:
            break
        time.sleep(1)
    if proc.poll() is not None:
        sys.exit(f"error: the run ended before step {args.kill_at_step}: {proc.stderr.read()[-2000:]}")
    killed_at = json.load(open(meta))["step"]
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    t_kill = time.time() - t0
    p = subprocess.run(cmd + ["--resume"], capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"error: the resumed run failed: {p.stderr[-2000:]}")
    with open(os.path.join(run_dir, "summary.json")) as f:
        resumed = json.load(f)
    diff = [abs(a - b) for a, b in zip(resumed["scores"], record["scores"])]
    out = {"cell": args.cell, "killed_at_step": killed_at, "steps": resumed["results"]["bc"]["steps"],
           "recorded_scores": record["scores"], "resumed_scores": resumed["scores"],
           "max_abs_score_difference": max(diff), "identical": resumed["scores"] == record["scores"],
           "recorded_commit": record["commit"], "recorded_final_train_loss": record["results"]["bc"]["final_train_loss"],
           "resumed_final_train_loss": resumed["results"]["bc"]["final_train_loss"],
           "killed_after_s": round(t_kill, 1), "wall_s": round(time.time() - t0, 1),
           "command": "python experiments/bc_resume.py " + " ".join(argv if argv is not None else sys.argv[1:]),
           "commit": git_commit(), "device": device_name()}
    atomic_write_json(args.out, out)
    print(json.dumps({k: out[k] for k in ("cell", "killed_at_step", "max_abs_score_difference", "identical",
                                          "wall_s")}))


if __name__ == "__main__":
    main()
