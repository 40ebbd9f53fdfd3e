"""Run directories: one process at a time, and no unnoticed reuse.

* ``RunDirLock(paths)``: an exclusive lock per directory, the file ``<dir>/.lock`` created
  with ``O_CREAT | O_EXCL`` and holding the owner's pid, host and start time. A second
  process gets ``UserError`` naming the owner. A lock whose owner is gone (its pid no longer
  runs on this host) is stale: it is taken over with a warning. Released on exit; a
  directory the lock created and nothing else wrote into is removed again, so a rejected run
  leaves nothing behind.
* ``prepare(run_dir, name, identity, resume, overwrite)``: refuses a directory holding
  another run, or this run without ``--resume``; ``--overwrite`` empties it (the lock stays).
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import sys
import time

from mboil_jax.errors import UserError

LOCK = ".lock"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


class RunDirLock:
    """Context manager holding ``<dir>/.lock`` for every directory in ``paths``."""

    def __init__(self, paths, warn=lambda msg: print(msg, file=sys.stderr, flush=True)):
        self.paths = sorted({os.path.abspath(p) for p in paths})
        self.warn = warn
        self.held: list[str] = []
        self.created: list[str] = []

    def __enter__(self):
        try:
            for p in self.paths:
                self._acquire(p)
        except BaseException:
            self.release()
            raise
        return self

    def __exit__(self, *exc):
        self.release()
        return False

    def _acquire(self, path: str) -> None:
        if not os.path.isdir(path):
            os.makedirs(path)
            self.created.append(path)
        lock = os.path.join(path, LOCK)
        me = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
              "command": " ".join(sys.argv)}
        for _ in range(2):
            try:
                fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                owner = self._owner(lock)
                if owner is None or (owner.get("host") == me["host"] and not _alive(int(owner.get("pid", -1)))):
                    self.warn(f"warning: taking over the stale lock {lock} (held by pid {owner and owner.get('pid')} "
                              f"on {owner and owner.get('host')}, which no longer runs)")
                    try:
                        os.unlink(lock)
                    except FileNotFoundError:
                        pass
                    continue
                raise UserError(f"run directory {path} is in use by another process: pid {owner.get('pid')} on "
                                f"{owner.get('host')}, started {owner.get('started')} ({owner.get('command')}); "
                                f"wait for it or stop it (a lock left by a crashed run on another host: delete {lock})") from None
            with os.fdopen(fd, "w") as f:
                json.dump(me, f)
            self.held.append(path)
            return
        raise UserError(f"could not take the lock {lock}: another process took it meanwhile")

    @staticmethod
    def _owner(lock: str) -> dict | None:
        try:
            with open(lock) as f:
                return json.load(f)
        except (OSError, ValueError):
            return None  # unreadable or half-written: treated as stale

    def release(self) -> None:
        for path in reversed(self.held):
            try:
                os.unlink(os.path.join(path, LOCK))
            except FileNotFoundError:
                pass
        for path in reversed(self.created):
            try:
                os.rmdir(path)  # only if the run wrote nothing into it
            except OSError:
                pass
        self.held, self.created = [], []


def prepare(run_dir: str, name: str, identity, resume: bool, overwrite: bool,
            defaults: dict | None = None) -> None:
    """Refuses a directory holding another run (or this one without --resume);
    ``overwrite`` empties it, keeping the lock. ``defaults``: field -> default of the config;
    a field the stored identity lacks (added to the config since that run started) counts
    as its default, so such a run resumes where the new field is left at its default."""
    cfg_path = os.path.join(run_dir, name)
    if os.path.exists(cfg_path):
        with open(cfg_path) as f:
            old = json.load(f)
        if defaults:
            fill = lambda o: {**{k: dv for k, dv in defaults.items() if k not in o}, **o} if isinstance(o, dict) else o  # noqa: E731
            old = [fill(o) for o in old] if isinstance(old, list) else fill(old)
        if overwrite:
            for entry in os.listdir(run_dir):
                if entry != LOCK:
                    p = os.path.join(run_dir, entry)
                    shutil.rmtree(p) if os.path.isdir(p) and not os.path.islink(p) else os.unlink(p)
        elif old != identity:
            if isinstance(old, dict) and isinstance(identity, dict):
                diff = sorted(k for k in set(old) | set(identity) if old.get(k) != identity.get(k))
                what = f"a different config (fields {diff})"
            else:
                what = "a different set of cells"
            raise UserError(f"run directory {run_dir} holds {what}; "
                            "pass --overwrite to replace it or choose another --run-dir")
        elif not resume:
            raise UserError(f"run directory {run_dir} already holds this run; pass --resume to continue it "
                            "or --overwrite to start again")
    elif resume and os.path.exists(run_dir) and [e for e in os.listdir(run_dir) if e != LOCK]:
        raise UserError(f"--resume: {run_dir} has no {name}")
