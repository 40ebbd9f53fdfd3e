"""D4RL HDF5 and Minari-layout imports, built locally with h5py (no download)."""

import json
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest

from mboil_jax.data import DatasetError, load_dataset
from mboil_jax.data.generate import collect
from mboil_jax.data.importers import from_d4rl_hdf5, from_minari


@pytest.fixture(scope="module")
def source():
    return collect("hopper", lambda o, r: r.uniform(-1, 1, (len(o), 3)), 1500, np.random.default_rng(0), num_envs=3)


def write_d4rl(path, ds, with_next=True, drop=()):
    with h5py.File(path, "w") as f:
        for k in ("observations", "actions", "rewards", "terminals", "timeouts"):
            if k not in drop:
                f[k] = getattr(ds, k)
        if with_next:
            f["next_observations"] = ds.next_observations
        f["infos/qpos"] = ds.qpos
        f["infos/qvel"] = ds.qvel


def test_d4rl_with_next_observations_round_trips(source, tmp_path):
    p = str(tmp_path / "d4rl.hdf5")
    write_d4rl(p, source)
    ds = from_d4rl_hdf5(p)
    np.testing.assert_array_equal(ds.observations, source.observations)
    np.testing.assert_array_equal(ds.next_observations, source.next_observations)
    np.testing.assert_array_equal(ds.qpos, source.qpos)
    assert ds.num_episodes == source.num_episodes


def test_d4rl_without_next_observations_rebuilds_them(source, tmp_path):
    p = str(tmp_path / "old.hdf5")
    write_d4rl(p, source, with_next=False)
    ds = from_d4rl_hdf5(p)
    ends_timeout = int((source.timeouts & ~source.terminals).sum())
    assert len(ds) == len(source) - ends_timeout  # timeout rows dropped, terminal rows kept
    keep = ~(source.timeouts & ~source.terminals)
    np.testing.assert_array_equal(ds.observations, source.observations[keep])
    inner = np.r_[ds.episode[1:] == ds.episode[:-1], False]
    np.testing.assert_array_equal(ds.next_observations[inner], ds.observations[1:][inner[:-1]])


def test_d4rl_missing_key_is_named(source, tmp_path):
    p = str(tmp_path / "bad.hdf5")
    write_d4rl(p, source, drop=("actions",))
    with pytest.raises(DatasetError, match="'actions'"):
        from_d4rl_hdf5(p)


def write_minari(folder, ds):
    os.makedirs(os.path.join(folder, "data"))
    with h5py.File(os.path.join(folder, "data", "main_data.hdf5"), "w") as f:
        for i, e in enumerate(np.unique(ds.episode)):
            m = ds.episode == e
            g = f.create_group(f"episode_{i}")
            g["observations"] = np.concatenate([ds.observations[m], ds.next_observations[m][-1:]])
            g["actions"] = ds.actions[m]
            g["rewards"] = ds.rewards[m]
            g["terminations"] = ds.terminals[m]
            g["truncations"] = ds.timeouts[m] & ~ds.terminals[m]


def test_minari_layout_imports_without_qpos(source, tmp_path):
    folder = str(tmp_path / "minari_ds")
    write_minari(folder, source)
    ds = from_minari(folder)
    np.testing.assert_array_equal(ds.observations, source.observations)
    np.testing.assert_array_equal(ds.next_observations, source.next_observations)
    assert ds.qpos is None and ds.num_episodes == source.num_episodes


def test_import_cli_validates_dims(source, tmp_path):
    p = str(tmp_path / "d4rl.hdf5")
    write_d4rl(p, source)
    out = str(tmp_path / "out.npz")
    r = subprocess.run([sys.executable, "-m", "mboil_jax.data", "import", p, "--from", "d4rl-hdf5", "--env", "hopper",
                        "--kind", "n", "--out", out], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["size"] == len(source)
    assert len(load_dataset(out, env="hopper")) == len(source)
    r = subprocess.run([sys.executable, "-m", "mboil_jax.data", "import", p, "--env", "halfcheetah",
                        "--out", str(tmp_path / "x.npz")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "observations" in r.stderr and "[N, 17]" in r.stderr
    assert not os.path.exists(tmp_path / "x.npz")


def test_dataset_written_by_minaris_own_collector(tmp_path, monkeypatch):
    """A dataset created by minari.DataCollector from Gymnasium's Hopper-v5 converts and validates."""
    minari = pytest.importorskip("minari")
    import warnings

    import gymnasium as gym

    from mboil_jax.data.schema import env_dims, validate_arrays

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari_home"))
    env = minari.DataCollector(gym.make("Hopper-v5"))
    steps = 0
    for i in range(4):
        env.reset(seed=i)
        for _ in range(1000):
            _, _, te, tr, _ = env.step(env.action_space.sample())
            steps += 1
            if te or tr:
                break
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env.create_dataset(dataset_id="mboil/hopper-test-v0", algorithm_name="random")
    folder = str(tmp_path / "minari_home" / "mboil" / "hopper-test-v0")
    ds = from_minari(folder)
    assert len(ds) == steps and ds.num_episodes == 4 and ds.qpos is None
    d, a, nq, nv = env_dims("hopper")
    validate_arrays(folder, ds.arrays(), d, a, nq, nv)
    assert ds.terminals.sum() >= 1
