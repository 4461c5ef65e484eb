import numpy as np
import pytest

from reranker.errors import InvalidTrajectoryError
from reranker.trajectory import EETrajectory, as_batch, validate_trajectory


def _traj(T=5):
    x = np.zeros((T, 8))
    x[:, 0] = np.linspace(0.3, 0.5, T)
    x[:, 3] = 1.0  # qx = 1: the top-down hand
    x[:, 7] = np.linspace(0, 1, T)
    return x


def test_valid_trajectory_round_trips_and_renormalises():
    x = _traj()
    x[2, 3:7] = [1.0005, 0, 0, 0]
    out = validate_trajectory(x)
    assert out.shape == (5, 8)
    np.testing.assert_allclose(np.linalg.norm(out[:, 3:7], axis=1), 1.0, atol=1e-12)
    t = EETrajectory(x)
    assert len(t) == 5 and t.positions.shape == (5, 3) and t.quaternions.shape == (5, 4)
    with pytest.raises(ValueError):
        t.data[0, 0] = 1.0  # read-only


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda x: x[:, :7], r"shape \(T, 8\)"),
        (lambda x: x[None], r"shape \(T, 8\)"),
        (lambda x: x[:1], "2 <= T"),
        (lambda x: np.where(np.arange(8) == 1, np.nan, x), "non-finite value nan at waypoint 0, column 1"),
        (lambda x: x * np.array([1, 1, 1, 2, 2, 2, 2, 1]), "quaternion at waypoint 0 has norm 2"),
        (lambda x: x + np.array([0, 0, 0, 0, 0, 0, 0, 0.5]), "gripper command at waypoint 3 is 1.25"),
        (lambda x: "abc", "numeric array"),
    ],
)
def test_invalid_trajectories_name_the_problem(mutate, match):
    with pytest.raises(InvalidTrajectoryError, match=match):
        validate_trajectory(mutate(_traj()))


def test_batch_validation():
    assert len(as_batch([_traj(), EETrajectory(_traj(7))])) == 2
    assert len(as_batch(np.stack([_traj(), _traj()]))) == 2
    with pytest.raises(InvalidTrajectoryError, match="empty"):
        as_batch([])
    with pytest.raises(InvalidTrajectoryError, match=r"candidates\[1\]"):
        as_batch([_traj(), _traj()[:, :6]])
    with pytest.raises(InvalidTrajectoryError, match="sequence"):
        as_batch(_traj())


def test_resample_keeps_ends_switches_and_unit_quaternions():
    from scipy.spatial.transform import Rotation

    from reranker.trajectory import resample

    rng = np.random.default_rng(0)
    T0 = 13
    x = np.zeros((T0, 8))
    x[:, :3] = np.cumsum(rng.normal(0, 0.01, (T0, 3)), 0) + [0.5, 0, 0.3]
    x[:, 3:7] = Rotation.from_euler("xyz", np.c_[np.linspace(0, 1, T0), np.zeros(T0),
                                                 np.linspace(0, -0.5, T0)]).as_quat()
    x[7:, 7] = 1.0
    y = resample(x, 64)
    assert y.shape == (64, 8)
    np.testing.assert_allclose(y[[0, -1]], x[[0, -1]])
    np.testing.assert_allclose(np.linalg.norm(y[:, 3:7], axis=1), 1.0, atol=1e-9)
    assert set(np.unique(y[:, 7])) == {0.0, 1.0} and np.all(np.diff(y[:, 7]) >= 0)  # one switch, no ramp
    np.testing.assert_allclose(resample(x, T0), x, atol=1e-9)  # same length: the identity
    mid = resample(x[:2], 3)[1]
    np.testing.assert_allclose(mid[:3], x[:2, :3].mean(0))
    with pytest.raises(InvalidTrajectoryError, match="T must be an integer"):
        resample(x, 1)
