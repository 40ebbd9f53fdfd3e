"""Dataset generation determinism, round trip, loader errors, trajectory selection."""



import numpy as np
import pytest

from mboil_jax.data import DatasetError, load_dataset, save_dataset, select_trajectories
from mboil_jax.data.generate import collect


def random_dataset(size=3000, seed=0):
    rng = np.random.default_rng(seed)
    return collect("hopper", lambda o, r: r.uniform(-1, 1, (len(o), 3)), size, rng, num_envs=4)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    ds = random_dataset()
    path = str(tmp_path_factory.mktemp("ds") / "hopper_n.npz")
    side = save_dataset(path, ds, {"env": "hopper", "kind": "n"})
    return ds, path, side


def test_generation_is_deterministic():
    a, b, c = random_dataset(seed=1), random_dataset(seed=1), random_dataset(seed=2)
    assert a.checksum() == b.checksum() != c.checksum()
    for k, v in a.arrays().items():
        np.testing.assert_array_equal(v, b.arrays()[k])


def test_round_trip_and_checksum(saved):
    ds, path, side = saved
    back = load_dataset(path, env="hopper", kind="n")
    assert back.checksum() == side["sha256"] == ds.checksum()
    assert len(back) == 3000 and back.observations.dtype == np.float32
    np.testing.assert_allclose(back.observations, ds.observations)
    # episodes contiguous, ends flagged, next_obs continuity holds (validated on load)
    assert back.num_episodes >= 4


def _write(tmp_path, name, **changes):
    ds = random_dataset(1000)
    arrays = {k: v for k, v in ds.arrays().items()}
    arrays.update(changes)
    arrays = {k: v for k, v in arrays.items() if v is not None}
    p = str(tmp_path / name)
    np.savez(p, **arrays)
    return p


@pytest.mark.parametrize("change,field,needle", [
    ({"actions": None}, "actions", "missing key"),
    ({"observations": np.zeros((1000, 12), np.float32)}, "observations", "[N, 11]"),
    ({"rewards": np.full(1000, np.nan, np.float32)}, "rewards", "NaN"),
])
def test_loader_errors_name_file_field_expectation(tmp_path, change, field, needle):
    p = _write(tmp_path, "bad.npz", **change)
    with pytest.raises(DatasetError) as e:
        load_dataset(p, env="hopper")
    assert e.value.field == field and p in str(e.value) and needle in str(e.value)


def test_loader_rejects_truncated_file(saved, tmp_path):
    _, path, _ = saved
    raw = open(path, "rb").read()
    p = tmp_path / "trunc.npz"
    p.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(DatasetError, match="readable .npz"):
        load_dataset(str(p), env="hopper")


def test_loader_rejects_wrong_env(saved):
    _, path, _ = saved
    with pytest.raises(DatasetError, match="shape \\[N, 17\\]|'halfcheetah'"):
        load_dataset(path, env="halfcheetah")


def test_loader_rejects_broken_episode_boundary(tmp_path):
    ds = random_dataset(1000)
    timeouts = ds.timeouts.copy()
    term = ds.terminals.copy()
    ends = np.flatnonzero(np.diff(ds.episode) != 0)
    timeouts[ends[0]] = term[ends[0]] = False
    p = _write(tmp_path, "ep.npz", timeouts=timeouts, terminals=term)
    with pytest.raises(DatasetError, match="episode end"):
        load_dataset(p, env="hopper")


def test_select_trajectories_differs_per_seed(saved):
    ds, _, _ = saved
    picks = [select_trajectories(ds, 1, s).meta["selected_episodes"] for s in range(4)]
    assert len({tuple(p) for p in picks}) == 4
    three = select_trajectories(ds, 3, 0)
    assert three.num_episodes == 3
    with pytest.raises(ValueError, match="holds"):
        select_trajectories(ds, 10_000, 0)


def test_episode_index_derived_from_the_end_flags_when_absent(tmp_path):
    """D4RL-style arrays without 'episode': the index follows from terminals | timeouts."""
    ds = random_dataset(1000)
    p = _write(tmp_path, "noep.npz", episode=None)
    back = load_dataset(p, env="hopper")
    np.testing.assert_array_equal(back.episode, ds.episode)
    assert "derived" in back.meta["episode_derived"] and back.num_episodes == ds.num_episodes
    full = load_dataset(_write(tmp_path, "withep.npz"), env="hopper")
    assert "episode_derived" not in full.meta
    with pytest.raises(DatasetError, match="'episode'|'timeouts'"):  # without the end flags nothing is derived
        load_dataset(_write(tmp_path, "noflags.npz", episode=None, timeouts=None), env="hopper")


HOPPER_EXPERT_DET_SHA256 = "167ce4b9b7b14f42764930f95641b2c7dd8d4070e1de683778c817c5ff5a3c4c"
"""hopper expert_det, 50 episodes, seed 0, generator 2 (built on the 2-core CPU, 2026-12-21)"""


def _checksum_in_subprocess(code: str, **env) -> str:
    import json
    import os
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-c", code + "; import json; print(json.dumps(ds.checksum()))"],
                       env=dict(os.environ, JAX_PLATFORMS="cpu", **env), capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def _kernels():
    """OpenBLAS kernel sets this CPU can run: SkylakeX (what the H100 / H200 hosts' OpenBLAS picks)
    needs AVX-512."""
    from mboil_jax.data.generate import build_host

    return ("Haswell", "Prescott") + (("SkylakeX",) if build_host()["avx512"] else ())


def test_datasets_do_not_depend_on_the_blas_kernels():
    """OpenBLAS's kernels for other CPUs round the policies' float64 products differently in the
    last place; on the action grid (generator 2) the arrays are the same. Generator 1, without
    the grid, gives other arrays under other kernels (shown, so the check can fail)."""
    build = "from mboil_jax.data.generate import generate; ds = generate('hopper', 'expert_det', progress=False{})"
    raw_sums = {k: _checksum_in_subprocess(build.format(", generator=1"), OPENBLAS_CORETYPE=k) for k in _kernels()}
    if len(set(raw_sums.values())) == 1:
        pytest.skip("this CPU's OpenBLAS rounds alike under every kernel set: nothing to show")
    sums = {k: _checksum_in_subprocess(build.format(""), OPENBLAS_CORETYPE=k) for k in _kernels()}
    assert set(sums.values()) == {HOPPER_EXPERT_DET_SHA256}, sums


def test_generator_1_rebuilds_the_recorded_cells_demonstrations_under_their_kernels():
    """The recorded hopper cells' deterministic demonstrations (built on an H200 host before
    generator 2) come out bit for bit from generator 1 under OpenBLAS's SkylakeX kernels."""
    import json
    import os

    from mboil_jax.data.generate import build_host

    if not build_host()["avx512"]:
        pytest.skip("OpenBLAS's SkylakeX kernels need AVX-512")
    # the cell's record on deterministic demonstrations: current, or replaced since (cells_stale/)
    results = os.path.join(os.path.dirname(__file__), "..", "experiments", "results")
    records = [json.load(open(p)) for p in (os.path.join(results, d, "hopper-alg2-w-e3-behaviour-h10.json")
                                            for d in ("cells", "cells_stale")) if os.path.exists(p)]
    (recorded,) = [r["expert_sha256"] for r in records if "expert-sampled" not in os.path.basename(r["expert_data"])][:1]
    build = "from mboil_jax.data.generate import generate; ds = generate('hopper', 'expert_det', progress=False, generator=1)"
    assert _checksum_in_subprocess(build, OPENBLAS_CORETYPE="SkylakeX") == recorded


def test_expert_demonstrations_sampled_by_default_deterministic_on_request():
    """kind 'expert' records the expert's sampled actions (their deviation from tanh(mean)
    reported); 'expert_det' gives the deterministic demonstrations (the first steps of the data
    the committed cells were trained on; since the action grid, bits pinned by their checksum) and
    lives in another file."""
    from mboil_jax.data.generate import ACTION_GRID, dataset_path, generate

    det = generate("hopper", "expert_det", progress=False)
    # the first steps of all 50 episodes as the committed cells' demonstrations had them (built
    # before the action grid, which moves an action by at most 7.6e-6)
    first = np.flatnonzero(np.r_[True, det.episode[1:] != det.episode[:-1]])
    assert len(first) == 50 and np.all(np.bincount(det.episode) == 1000)
    np.testing.assert_allclose(det.observations[first].astype(np.float64).sum(0)[:3],
                               [62.52801191807, 3.467820381047e-03, 2.257874107454e-02], rtol=1e-5)
    np.testing.assert_allclose([det.actions[first + t].astype(np.float64).sum(0) for t in range(3)],
                               [[33.673492968082, 28.253580272198, 22.778789132833],
                                [-29.895650267601, 31.531237930059, 41.090996623039],
                                [-42.996845841408, 41.892519772053, 47.970431089401]], rtol=1e-5)
    # pinned: a machine that builds other bits fails here (the grid was meant to prevent that)
    assert det.checksum() == HOPPER_EXPERT_DET_SHA256
    assert det.meta["generator"] == 2 and np.all(det.actions / ACTION_GRID == np.round(det.actions / ACTION_GRID))
    assert max(det.meta["action_noise"]["executed_minus_deterministic_std"]) < ACTION_GRID
    # the sidecar names what the bits depend on: the CPU and its BLAS kernels
    assert det.meta["built_on"]["cpu"] and isinstance(det.meta["built_on"]["avx512"], bool)
    assert det.meta["built_on"]["blas"] and all(b.split()[0] for b in det.meta["built_on"]["blas"])
    sampled = generate("hopper", "expert", size=3, progress=False)
    assert sampled.meta["sources"][0]["mode"] == "sampled" and sampled.meta["kind"] == "expert"
    dev = np.asarray(sampled.meta["action_noise"]["executed_minus_deterministic_std"])
    std = np.asarray(sampled.meta["action_noise"]["policy_std"])
    assert np.all(dev > 0.05) and np.all(std > dev * 0.5), (dev, std)
    assert dataset_path("hopper", "expert", None, 0) != dataset_path("hopper", "expert_det", None, 0)
    with pytest.raises(ValueError, match="expert_det"):
        generate("hopper", "expert_sac", progress=False)


def test_expert_reference_is_the_demonstrations_mean_return():
    from mboil_jax.data.generate import episode_returns, generate
    from mboil_jax.run.evaluate import expert_reference, reference_returns

    ds = generate("hopper", "expert_det", size=2, progress=False)
    (lo, hi), rec = expert_reference("hopper", ds, "demo.npz")
    assert lo == reference_returns("hopper")[0] and hi == pytest.approx(episode_returns(ds).mean())
    assert "2 complete episodes of demo.npz" in rec["expert_source"]
    (_, hi2), rec2 = expert_reference("hopper", ds.subset(np.arange(100)), "part.npz")
    assert hi2 == rec2["manifest_expert"] and "no complete episode" in rec2["expert_source"]
