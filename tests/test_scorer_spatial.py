"""Table-plane positional encoding: token rays land where the MuJoCo camera sees them; the option trains."""

import gymnasium as gym
import numpy as np
import torch

import envs  # noqa: F401
from envs.tabletop.scene import HEAD_FOVY, HEAD_POS, HEAD_TARGET
from reranker.scorer.config import SpatialConfig
from reranker.scorer.spatial import fourier_features, segment_features, token_table_xy
from reranker.viz import project_points


def test_token_points_project_back_onto_their_token_centres():
    cfg = SpatialConfig()
    assert cfg.camera_pos == HEAD_POS and cfg.camera_target == HEAD_TARGET and cfg.fovy_deg == HEAD_FOVY
    rows = cols = 8
    xy = token_table_xy(HEAD_POS, HEAD_TARGET, HEAD_FOVY, rows, cols, plane_z=0.03)
    env = gym.make("TabletopPanda-v0").unwrapped
    env.reset(seed=0)
    pts = np.c_[xy, np.full(len(xy), 0.03)]
    H = W = 224
    uv = project_points(env.model, env.data, "head", pts, (H, W))  # (P, 2) pixel (col, row)
    r, c = np.meshgrid((np.arange(rows) + 0.5) * H / rows, (np.arange(cols) + 0.5) * W / cols, indexing="ij")
    np.testing.assert_allclose(uv, np.c_[c.ravel(), r.ravel()], atol=0.5)
    env.close()


def test_fourier_and_segment_features():
    xy = torch.tensor([[0.5, -0.1]])
    f = fourier_features(xy, 4, 0.04, 2.0)
    assert f.shape == (1, 16) and torch.allclose(f[:, :4].pow(2) + f[:, 4:8].pow(2), torch.ones(1, 4))  # x: sin, cos; then y
    x = torch.zeros(2, 20, 8)
    x[..., 0] = torch.linspace(0, 1, 20)
    seg = segment_features(x, torch.tensor([20, 5]), 16, 4, 0.04, 2.0)
    assert seg.shape == (2, 2, 16)
    # the short trajectory's second segment is its last waypoint repeated
    torch.testing.assert_close(seg[1, 1], fourier_features(x[1, 4, :2], 4, 0.04, 2.0))
