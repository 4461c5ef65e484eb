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



@pytest.mark.parametrize("bad", [None, "nan", "quat", "gripper"])
def test_the_vectorised_batch_is_the_one_by_one_validation(bad):
    """``as_batch`` takes an equal-length batch through ``valid_stack`` (all checks at once): the same arrays as
    ``validate_trajectory`` one at a time, renormalised quaternions included, and for a batch with one bad
    trajectory the same error, naming it."""
    rng = np.random.default_rng(0)
    X = np.stack([_traj(9) for _ in range(6)])
    X[..., :3] += rng.normal(0, 0.01, X[..., :3].shape)
    X[..., 3:7] += rng.normal(0, 1e-4, X[..., 3:7].shape)  # within the unit tolerance: renormalised
    if bad == "nan":
        X[4, 2, 1] = np.nan
    elif bad == "quat":
        X[4, 2, 3:7] *= 2.0
    elif bad == "gripper":
        X[4, 3, 7] = 1.5
    if bad is not None:
        with pytest.raises(InvalidTrajectoryError, match=r"candidates\[4\].*waypoint [23]"):
            as_batch(X)
        return
    for batch in (X, list(X)):
        out = as_batch(batch)
        assert len(out) == 6
        for got, x in zip(out, X, strict=True):
            np.testing.assert_array_equal(got, validate_trajectory(x))
    assert not np.shares_memory(as_batch(X)[0], X)  # a copy: the caller's array is never renormalised in place


def test_padding_stacks_equal_lengths_and_pads_the_others():
    from reranker.scorer.data import pad_trajectories

    a, b = _traj(5), _traj(7)
    x, lengths = pad_trajectories([a, a + 0.01])
    assert x.dtype == torch_float32() and x.shape == (2, 5, 8) and lengths.tolist() == [5, 5]
    np.testing.assert_array_equal(x[1].numpy(), (a + 0.01).astype(np.float32))
    x, lengths = pad_trajectories([a, b])
    assert x.shape == (2, 7, 8) and lengths.tolist() == [5, 7] and (x[0, 5:] == 0).all()
    np.testing.assert_array_equal(x[0, :5].numpy(), a.astype(np.float32))


def torch_float32():
    import torch

    return torch.float32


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
