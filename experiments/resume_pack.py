"""Pack the directories of the groups ``run_all.py --run`` stopped before they finished, so
that a later ``--run`` on another machine resumes them (``run_all.py --partial``).

    python experiments/resume_pack.py RUN_ALL_JSON RUNS_ROOT OUT.tgz
    python experiments/resume_pack.py --unfinished RUNS_ROOT OUT.tgz

The second form packs every run directory directly under ``RUNS_ROOT`` that holds a
``checkpoints/`` folder and no ``summary.json`` (trainer runs stopped at a budget, e.g.
``gpu_advil_rollouts.sh``'s; ``python -m mboil_jax.train ... --resume`` continues each).

Reads ``summary.groups_stopped`` of ``RUN_ALL_JSON`` (``results/run_all.json``) and writes
``OUT.tgz`` with each listed directory relative to ``RUNS_ROOT``, keeping only the newest complete
checkpoint of every ``checkpoints/`` folder (orbax keeps two; the older one and half-written
``*.orbax-checkpoint-tmp-*`` folders are left out, as is a finished BC's training state). Unpack it under the same ``--runs-root``
(``tar xzf OUT.tgz -C RUNS_ROOT``). Writes nothing and exits 0 when no group was stopped;
the archive is written beside and renamed, so a cut-off pack leaves no partial file.
"""

from __future__ import annotations

import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the package, not installed on a GPU host
from mboil_jax.util.io import atomic_write_tgz  # noqa: E402


def kept(path: str) -> bool:
    """Whether ``path`` (inside a run directory) goes into the archive: not an older or
    half-written checkpoint, and not the training state of a dataset policy that finished
    training (``NAME_training/`` beside ``NAME.trained.json``: ``dataset_policy`` resumes from
    its saved policy then)."""
    parent, name = os.path.split(path)
    if name.endswith("_training") and os.path.exists(os.path.join(parent, name[:-len("_training")] + ".trained.json")):
        return False
    if os.path.basename(parent) != "checkpoints":
        return True
    steps = [int(d) for d in os.listdir(parent) if d.isdigit()]
    return name.isdigit() and int(name) == max(steps)


def pack(run_all_json: str, runs_root: str, out: str) -> list[str]:
    """Writes ``out`` with the stopped groups' directories; returns them (relative to ``runs_root``)."""
    with open(run_all_json) as f:
        stopped = json.load(f)["summary"].get("groups_stopped") or []
    root = os.path.abspath(runs_root)
    dirs = sorted({os.path.relpath(os.path.abspath(d), root) for g in stopped for d in g["dirs"]})
    outside = [d for d in dirs if d.startswith("..")]
    if outside:
        raise ValueError(f"{run_all_json}: groups_stopped lists directories outside {runs_root}: {outside}")
    if not dirs:
        return []
    atomic_write_tgz(out, root, dirs, keep=lambda ti: kept(os.path.join(root, ti.name)))
    return dirs


def pack_unfinished(runs_root: str, out: str) -> list[str]:
    """Writes ``out`` with the run directories under ``runs_root`` that checkpointed and did not
    finish (no ``summary.json``); returns them (relative to ``runs_root``)."""
    root = os.path.abspath(runs_root)
    dirs = sorted(d for d in (os.listdir(root) if os.path.isdir(root) else [])
                  if os.path.isdir(os.path.join(root, d, "checkpoints"))
                  and not os.path.exists(os.path.join(root, d, "summary.json")))
    if dirs:
        atomic_write_tgz(out, root, dirs, keep=lambda ti: kept(os.path.join(root, ti.name)))
    return dirs


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    usage = "\n".join(line.strip() for line in __doc__.strip().splitlines()[3:5])
    if argv[:1] == ["--unfinished"] and len(argv) == 3:
        dirs = pack_unfinished(*argv[1:])
        print(json.dumps({"archive": argv[2] if dirs else None, "dirs": dirs}))
        return 0
    if len(argv) != 3 or argv[0].startswith("--"):
        print(usage, file=sys.stderr)
        return 2
    dirs = pack(*argv)
    print(json.dumps({"archive": argv[2] if dirs else None, "dirs": dirs}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
