"""Where a result came from: the source commit, the hardware, the command and the wall time."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import time


RESULT_PATHS = ("experiments/results", "benchmarks/logs")
"""Where runs write their records: edits there (a record written or set aside by the run
itself) do not make the source ``+dirty``."""


def git_commit(checkout: str | None = None) -> str:
    """HEAD of the source checkout (``MBOIL_COMMIT`` overrides it: a copied tree whose git
    metadata may be stale, such as a remote machine's), ``+dirty`` with uncommitted edits to
    tracked files outside ``RESULT_PATHS``. ``checkout``: a directory inside the repository
    (default: this package's)."""
    if os.environ.get("MBOIL_COMMIT"):
        return os.environ["MBOIL_COMMIT"]
    here = checkout or os.path.dirname(__file__)
    try:
        top = subprocess.check_output(["git", "rev-parse", "--show-toplevel"], cwd=here,
                                      stderr=subprocess.DEVNULL, text=True).strip()
        head = subprocess.check_output(["git", "rev-parse", "HEAD"], cwd=top, stderr=subprocess.DEVNULL, text=True).strip()
        excluded = [f":(exclude){p}" for p in RESULT_PATHS]
        dirty = subprocess.check_output(["git", "status", "--porcelain", "--untracked-files=no", "--", "."] + excluded,
                                        cwd=top, stderr=subprocess.DEVNULL, text=True).strip()
        return head + ("+dirty" if dirty else "")
    except Exception:
        return "unknown"


def device_name() -> str:
    """JAX's first device and the host, e.g. ``gpu:NVIDIA H100 80GB HBM3 (x86_64, 16 cores)``."""
    import jax

    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', '')} ({platform.processor() or platform.machine()}, {os.cpu_count()} cores)"


def record(t0: float, script: str | None = None) -> dict:
    """``command``, ``commit``, ``device`` and ``wall_s`` (since ``t0``) for a result file;
    ``script``: the command's program as the user types it (default: ``sys.argv[0]``)."""
    return {"command": " ".join([script or sys.argv[0]] + sys.argv[1:]), "commit": git_commit(),
            "device": device_name(), "wall_s": round(time.time() - t0, 1)}
