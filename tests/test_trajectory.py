"""The interaction trajectory's versioned .npz keeps what the estimator measured (solver.trajectory)."""

import numpy as np
import pytest

import solver
from solver.trajectory import InteractionTrajectory

from support.pressing import Press, finger_compliance, pressing_take


def test_trajectory_file_keeps_intervals_noise_and_tracks(tmp_path, hand):
    take = pressing_take(hand, [Press(0.35, 0.5, 1.0, fingers=("index", "thumb"))], finger_compliance(hand, 5.0))
    traj = solver.estimate_interaction(hand, take.times, take.theta, take.tracks)
    traj.save(tmp_path / "t.icap.npz")
    back = solver.InteractionTrajectory.load(tmp_path / "t.icap.npz")
    e, b = traj.events[0], back.events[0]
    np.testing.assert_array_equal(b.interval, e.interval)
    np.testing.assert_array_equal(b.snr, e.snr)
    np.testing.assert_array_equal(b.angle_snr, e.angle_snr)
    assert b.tracks == e.tracks and b.window == e.window and b.method == "eiv"
    np.testing.assert_array_equal(back.noise.angle, traj.noise.angle)
    np.testing.assert_array_equal(back.noise.tracks[1].force_cov, traj.noise.tracks[1].force_cov)
    np.testing.assert_array_equal(b.flagged, e.flagged)


def test_trajectory_file_round_trip_and_errors(tmp_path, hand):
    take = pressing_take(hand, [Press(0.35, 0.5, 1.0)], finger_compliance(hand, 5.0), seed=1)
    root = np.broadcast_to(np.eye(4), (len(take.times), 4, 4))
    traj = solver.estimate_interaction(hand, take.times, take.theta, take.tracks, root=root)
    path = tmp_path / "take.icap.npz"
    traj.save(path)
    back = InteractionTrajectory.load(path)
    np.testing.assert_array_equal(back.theta_r, traj.theta_r)
    np.testing.assert_array_equal(back.compliance, traj.compliance)
    np.testing.assert_array_equal(back.root, traj.root)
    assert len(back.events) == len(traj.events)
    np.testing.assert_array_equal(back.events[0].valid, traj.events[0].valid)
    np.testing.assert_array_equal(back.events[0].source, traj.events[0].source)
    assert back.events[0].frame == traj.events[0].frame
    damaged = tmp_path / "damaged.npz"
    damaged.write_bytes(path.read_bytes()[:200])
    with pytest.raises(ValueError, match="damaged.npz: not a readable interaction trajectory"):
        InteractionTrajectory.load(damaged)
    other = tmp_path / "other.npz"
    np.savez(other, format=np.array("icap.InteractionTrajectory"), version=np.array(7))
    with pytest.raises(ValueError, match="other.npz: interaction trajectory version 7 is not supported"):
        InteractionTrajectory.load(other)
    # a write that fails half-way (a full disk) leaves the file as it was, and no partial one
    before = path.read_bytes()

    def full_disk(fh, **arrays):
        fh.write(b"PK\x03\x04 half a zip")
        raise OSError(28, "No space left on device")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(np, "savez_compressed", full_disk)
        with pytest.raises(OSError, match="No space"):
            traj.save(path)
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["take.icap.npz", "damaged.npz", "other.npz"]
    )


def test_a_version_one_file_still_loads(tmp_path):
    """The layout the first release wrote: three event ints, four event floats, no noise."""
    T, n = 5, 3
    path = tmp_path / "v1.npz"
    np.savez(
        path,
        format=np.array("icap.InteractionTrajectory"),
        version=np.array(1),
        times=np.arange(T) / 500,
        theta_r=np.zeros((T, n)),
        compliance=np.ones((T, n)),
        has_root=np.array(False),
        root=np.zeros((0, 4, 4)),
        torque=np.zeros((0, n)),
        ev_int=np.array([[2, 4, 0]]),
        ev_float=np.stack([np.full(n, 1.5), np.full(n, 1.5), np.full(n, 0.1), np.full(n, 0.01)])[None],
        ev_valid=np.ones((1, n), bool),
        ev_source=np.full((1, n), "estimate"),
        ev_reason=np.full((1, n), ""),
        issues=np.array(["an old issue"]),
    )
    back = InteractionTrajectory.load(path)
    e = back.events[0]
    assert (e.frame, e.end, e.tracks) == (2, 4, (0,)) and back.noise is None and back.issues == ["an old issue"]
    np.testing.assert_array_equal(e.estimate, 1.5)
    assert np.isnan(e.interval).all() and np.isnan(e.snr).all()
