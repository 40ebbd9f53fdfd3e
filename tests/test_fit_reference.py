"""The run log's model-quality reading: a fit of the reference's data is compared with it,
any other data is not."""

import json

from mboil_jax.run.fit_reference import REFERENCE_FILE, load_references, quality


def test_shipped_reference_has_hopper_and_walker2d_full_fits():
    refs = load_references()
    assert {"hopper", "walker2d"} <= set(refs), REFERENCE_FILE
    for r in refs.values():
        assert r["kind"] == "w" and r["transitions"] == 1_000_000 and r["stop"] == "early_stopping"
        assert 0 < r["holdout_mse"] < 0.1 and r["command"].startswith("python benchmarks/fit_time.py")


def test_quality_only_for_the_reference_data(tmp_path):
    p = tmp_path / "ref.json"
    p.write_text(json.dumps({"hopper": {"holdout_mse": 0.002, "kind": "w", "transitions": 1000, "epochs": 9,
                                        "stop": "early_stopping", "device": "cpu", "commit": "abc"}}))
    q = quality(0.006, {"env": "hopper", "kind": "w"}, 1000, str(p))
    assert abs(q["over_reference"] - 3.0) < 1e-12 and q["reference_holdout_mse"] == 0.002
    assert quality(0.006, {"env": "hopper", "kind": "n"}, 1000, str(p)) is None  # other data
    assert quality(0.006, {"env": "hopper", "kind": "w"}, 999, str(p)) is None  # other size
    assert quality(0.006, {"env": "walker2d", "kind": "w"}, 1000, str(p)) is None  # no reference
    assert quality(0.006, {"env": "hopper", "kind": "w"}, 1000, str(tmp_path / "missing.json")) is None
