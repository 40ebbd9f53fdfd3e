"""The host loop's chunk pipeline (``host_loop.run_chunks``): the next chunk is dispatched
before the host's work on the last one, and stops and faults keep the same meaning."""

import types

import numpy as np
import pytest

from mboil_jax.run.host_loop import run_chunks


def _fake(events, bad_epoch=None):
    """A chunk function adding n to every parameter; the chunk starting at ``bad_epoch`` has a
    non-finite metric at its second epoch."""

    def run_chunk(states, data, keys):
        start, n = keys
        events.append(("dispatch", start))
        metrics = {"loss": np.ones((2, n))}
        if start == bad_epoch:
            metrics["loss"][:, 1] = np.nan
        return types.SimpleNamespace(policy=states.policy + n, disc=states.disc), metrics

    def progress(epoch, n, states, metrics):
        events.append(("progress", epoch))
        assert metrics["loss"].shape == (2, n) and float(states.policy[0]) == epoch

    return run_chunk, progress


def _start():
    return types.SimpleNamespace(policy=np.zeros(2), disc=np.zeros(1))


def test_next_chunk_is_dispatched_before_the_last_ones_host_work():
    events = []
    run_chunk, progress = _fake(events)
    states, epoch = run_chunks(run_chunk, _start(), None, lambda e, n: (e, n), 0, 7, 2, progress)
    assert epoch == 7 and float(states.policy[0]) == 7  # the same chunks as one after the other
    assert events == [("dispatch", 0), ("dispatch", 2), ("progress", 2), ("dispatch", 4), ("progress", 4),
                      ("dispatch", 6), ("progress", 6), ("progress", 7)]


def test_a_stop_after_a_chunk_keeps_its_progress_and_drops_the_chunk_in_flight():
    events = []
    run_chunk, progress = _fake(events)
    with pytest.raises(KeyboardInterrupt):
        run_chunks(run_chunk, _start(), None, lambda e, n: (e, n), 0, 8, 2, progress,
                   should_stop=lambda: ("progress", 2) in events)
    assert events == [("dispatch", 0), ("dispatch", 2), ("progress", 2)]


def test_a_non_finite_chunk_raises_after_the_last_good_ones_progress():
    events = []
    run_chunk, progress = _fake(events, bad_epoch=2)
    with pytest.raises(FloatingPointError, match=r"non-finite \['loss'\] at epoch 3; kept"):
        run_chunks(run_chunk, _start(), None, lambda e, n: (e, n), 0, 8, 2, progress, fault_note=lambda: "; kept")
    assert events == [("dispatch", 0), ("dispatch", 2), ("progress", 2)]  # chunk 2-4 never reaches progress
