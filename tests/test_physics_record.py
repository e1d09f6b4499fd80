"""The pose log streamed to disk (sjrl.physics.record.PoseLog)."""

from __future__ import annotations

import numpy as np

from sjrl.physics.record import POSE_BUFFER, PoseLog


def test_a_streamed_log_reads_back_as_the_arrays_it_was_given(tmp_path):
    rng = np.random.default_rng(0)
    k, n = 2 * POSE_BUFFER + 17, 5  # several flushes and a partial buffer
    times = np.cumsum(rng.uniform(0.05, 0.15, k))
    poses = rng.normal(0.0, 10.0, (k, n, 3))
    path = tmp_path / "out" / "p.npz"
    log = PoseLog(path, n, radius=0.3, cell=1.25)
    for t, pose in zip(times, poses, strict=True):
        log.append(t, pose)
    log.close()
    with np.load(path) as z:
        assert set(z.files) == {"t", "pose", "radius", "cell"}
        np.testing.assert_array_equal(z["t"], times)
        assert z["pose"].dtype == np.float32
        np.testing.assert_array_equal(z["pose"], poses.astype(np.float32))
        assert float(z["radius"]) == 0.3 and float(z["cell"]) == 1.25
    # Only the .npz is left: the temporary files are gone.
    assert [p.name for p in path.parent.iterdir()] == ["p.npz"]


def test_a_discarded_log_leaves_nothing(tmp_path):
    log = PoseLog(tmp_path / "p.npz", 2, radius=0.3, cell=1.0)
    for k in range(POSE_BUFFER + 1):
        log.append(0.1 * k, np.zeros((2, 3)))
    log.discard()
    assert list(tmp_path.iterdir()) == []


def test_memory_holds_one_buffer_whatever_the_length(tmp_path):
    log = PoseLog(tmp_path / "p.npz", 256, radius=0.3, cell=1.0)
    held = log._pose.nbytes
    for k in range(4 * POSE_BUFFER):
        log.append(0.1 * k, np.zeros((256, 3)))
    assert log._pose.nbytes == held == POSE_BUFFER * 256 * 3 * 4
    assert log.count == 4 * POSE_BUFFER
    log.close()
