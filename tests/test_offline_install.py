"""scripts/offline_install.sh: a missing package without a wheel fails with its name, unless the
job lists it in OFFLINE_OPTIONAL (then it is skipped and the rest installs)."""

import os
import stat
import subprocess
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "offline_install.sh"

# a stand-in python3: `import mujoco.mjx`, `import brax` and `import tyro` fail (missing), every
# other import succeeds (present); `python3 -m pip ...` writes its arguments to $PIP_LOG
FAKE_PYTHON = """#!/usr/bin/env bash
if [ "$1" = "-c" ]; then
  case "$2" in "import mujoco.mjx"|"import brax"|"import tyro") exit 1;; *) exit 0;; esac
fi
if [ "$1" = "-m" ] && [ "$2" = "pip" ]; then echo "$@" > "$PIP_LOG"; exit 0; fi
exit 3
"""


def _run(tmp_path, optional=None):
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir(exist_ok=True)
    py = bin_dir / "python3"
    py.write_text(FAKE_PYTHON)
    py.chmod(py.stat().st_mode | stat.S_IEXEC)
    (tmp_path / "site").mkdir(exist_ok=True)  # pip --target would create it
    wheels = tmp_path / "wheels"
    wheels.mkdir(exist_ok=True)
    (wheels / "tyro-1.0.17-py3-none-any.whl").write_bytes(b"")  # only tyro has a wheel
    env = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}", "PIP_LOG": str(tmp_path / "pip.log")}
    env.pop("OFFLINE_OPTIONAL", None)
    if optional is not None:
        env["OFFLINE_OPTIONAL"] = optional
    return subprocess.run(["bash", str(SCRIPT), str(wheels), str(tmp_path / "site")], env=env,
                          capture_output=True, text=True)


def test_missing_wheel_fails_naming_the_package(tmp_path):
    r = _run(tmp_path)
    assert r.returncode == 2
    assert "no wheel for missing package 'mujoco-mjx'" in r.stderr
    assert not (tmp_path / "pip.log").exists()  # nothing installed


def test_optional_packages_are_skipped_and_the_rest_installs(tmp_path):
    r = _run(tmp_path, optional="mujoco-mjx brax")
    assert r.returncode == 0, r.stderr
    assert "skipped (optional, no wheel in" in r.stdout and ": mujoco-mjx" in r.stdout and ": brax" in r.stdout
    pip_args = (tmp_path / "pip.log").read_text()
    assert "tyro-1.0.17-py3-none-any.whl" in pip_args and "--no-index" in pip_args
    assert (tmp_path / "site" / "mboil_jax").is_symlink()


def test_an_optional_list_does_not_hide_other_missing_packages(tmp_path):
    r = _run(tmp_path, optional="brax")  # mujoco-mjx still missing and not optional
    assert r.returncode == 2 and "'mujoco-mjx'" in r.stderr
