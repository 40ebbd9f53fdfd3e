"""The unattended GPU scripts: they parse, and a bad CACHE_IN stops them before any work."""
import glob
import os
import subprocess

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPTS = sorted(glob.glob(os.path.join(ROOT, "experiments", "*.sh")) + glob.glob(os.path.join(ROOT, "scripts", "*.sh")))


def test_there_are_gpu_scripts_to_check():
    assert any(os.path.basename(s) == "gpu_penalty_fix.sh" for s in SCRIPTS)


@pytest.mark.parametrize("script", SCRIPTS, ids=os.path.basename)
def test_script_parses(script):
    r = subprocess.run(["bash", "-n", script], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("script", ["gpu_penalty_fix.sh", "gpu_fit_protocol.sh", "gpu_peers.sh"])
def test_pipeline_refuses_a_cache_in_that_is_not_a_folder(script, tmp_path):
    out = tmp_path / "out"
    cache = tmp_path / "cache"
    env = dict(os.environ, CACHE_IN=str(tmp_path / "missing"), MBOIL_CACHE=str(cache))
    r = subprocess.run(["bash", os.path.join(ROOT, "experiments", script), str(out), "100"],
                       capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 2
    assert "CACHE_IN" in r.stderr and "not a folder" in r.stderr
    assert not out.exists() and not cache.exists()  # nothing written, nothing copied


@pytest.mark.parametrize("script", ["gpu_penalty_fix.sh"])
def test_pipeline_states_its_usage_without_arguments(script):
    r = subprocess.run(["bash", os.path.join(ROOT, "experiments", script)], capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and "usage" in r.stderr
