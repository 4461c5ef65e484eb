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


def test_grounding_targets_and_loss():
    from reranker.scorer.train import grounding_loss, grounding_targets

    xy, known = grounding_targets([{"target_xy": "0.5,-0.1", "reference_xy": "0.4,0.2"}, {"target_xy": "0.6,0.0"}, {}])
    assert known.tolist() == [[True, True], [True, False], [False, False]]
    torch.testing.assert_close(xy[0], torch.tensor([[0.5, -0.1], [0.4, 0.2]]))
    token_xy = torch.tensor([[0.5, -0.1], [0.4, 0.2], [0.6, 0.0], [0.9, 0.9]])
    good = torch.full((3, 2, 4), -10.0)
    good[0, 0, 0] = good[0, 1, 1] = good[1, 0, 2] = 10.0  # each known head on its nearest token
    bad = good.flip(-1)
    assert grounding_loss(good, token_xy, xy, known) < 1e-3 < grounding_loss(bad, token_xy, xy, known)


def test_grounding_model_points_and_trains_a_step():
    import dataclasses

    from reranker.scorer.config import GroundingConfig, load_config
    from reranker.scorer.data import SyntheticAlignmentDataset, collate
    from reranker.scorer.model import PMAPModel, build_extractor, feature_spec
    from reranker.scorer.train import grounding_loss, grounding_targets

    from .test_scorer_helpers import TINY

    cfg = load_config(TINY)
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, spatial=SpatialConfig(enabled=True),
                                                             grounding=GroundingConfig(enabled=True)))
    ex = build_extractor(cfg)
    model = PMAPModel(cfg, feature_spec(cfg, ex))
    ds = SyntheticAlignmentDataset(4, seed=0, image_size=tuple(cfg.encoders.image_size))
    b = collate([ds[i] for i in range(4)], cfg.encoders.image_size)
    txt, m = ex.text(b.instructions)
    logits, pointer, plog = model.forward_with_pointer(ex.image(b.images), txt, m, b.trajectories, b.lengths)
    assert logits.shape == (4, 2) and pointer.shape == (4, 2, 2) and plog.shape == (4, 2, model.spec.n_image_tokens)
    xy, known = grounding_targets([{"target_xy": "0.5,0.0"}] * 4)
    loss = torch.nn.functional.cross_entropy(logits, b.labels) + grounding_loss(plog, model.img_table_xy, xy, known)
    loss.backward()
    assert torch.isfinite(loss) and model.point_q.weight.grad.abs().sum() > 0


def test_point_tokens_inverts_token_table_xy_and_marks_points_outside():
    from reranker.scorer.spatial import point_tokens

    sp = SpatialConfig()
    xy = token_table_xy(sp.camera_pos, sp.camera_target, sp.fovy_deg, 8, 8, sp.plane_z)
    pts = np.c_[xy, np.full(len(xy), sp.plane_z)]  # the point each token centre looks at
    assert (point_tokens(pts, sp.camera_pos, sp.camera_target, sp.fovy_deg, 8, 8) == np.arange(64)).all()
    behind = np.asarray(sp.camera_pos) - (np.asarray(sp.camera_target) - np.asarray(sp.camera_pos))
    far_left = [0.5, 5.0, 0.0]  # far off to the side, outside the field of view
    assert (point_tokens(np.array([behind, far_left]), sp.camera_pos, sp.camera_target, sp.fovy_deg, 8, 8) == -1).all()


def test_identity_targets_and_heads_learn_from_object_positions():
    import dataclasses

    from reranker.scorer.config import IdentityConfig, load_config
    from reranker.scorer.data import SyntheticAlignmentDataset, collate
    from reranker.scorer.model import PMAPModel, build_extractor, feature_spec, grid_shape
    from reranker.scorer.spatial import point_tokens
    from reranker.scorer.train import identity_loss, identity_targets

    from .test_scorer_helpers import TINY

    sp = SpatialConfig()
    xy = token_table_xy(sp.camera_pos, sp.camera_target, sp.fovy_deg, 4, 4, sp.plane_z)
    meta = [{"objects_xyz": f"apple={xy[5, 0]},{xy[5, 1]},{sp.plane_z};bowl={xy[10, 0]},{xy[10, 1]},{sp.plane_z};"
                            "lime=0.5,5.0,0.0",  # the lime is out of view
             "target": "apple", "reference": "bowl"},
            {"target": "apple"}]  # no object positions recorded: nothing to learn from
    names = {"apple": 0, "bowl": 1, "lime": 2}
    tok, txt = identity_targets(meta, names, sp, 4, 4, 1.0)
    assert tok[0, 5] == 0 and tok[0, 10] == 1 and (tok[0, [i for i in range(16) if i not in (5, 10)]] == 3).all()
    assert (tok[1] == -100).all() and txt.tolist() == [[0, 1], [0, -100]]
    assert point_tokens(np.array([[0.5, 5.0, 0.0]]), sp.camera_pos, sp.camera_target, sp.fovy_deg, 4, 4)[0] == -1

    cfg = load_config(TINY)
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, identity=IdentityConfig(enabled=True, max_objects=3)))
    ex = build_extractor(cfg)
    model = PMAPModel(cfg, feature_spec(cfg, ex))
    ds = SyntheticAlignmentDataset(2, seed=0, image_size=tuple(cfg.encoders.image_size))
    b = collate([ds[i] for i in range(2)], cfg.encoders.image_size)
    txt_tokens, m = ex.text(["pick up the apple", "pick up the apple"])
    rows, cols = grid_shape(cfg.encoders, model.spec.n_image_tokens)
    tok, txt = identity_targets(meta, names, sp, rows, cols, 1.0)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    losses = []
    for _ in range(30):
        logits, aux = model(ex.image(b.images), txt_tokens, m, b.trajectories, b.lengths, with_aux=True)
        assert aux["identity_image"].shape == (2, rows * cols, 4) and aux["identity_text"].shape == (2, 2, 3)
        loss = identity_loss(aux, tok, txt)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss))
    assert losses[-1] < 0.1 * losses[0]
    assert model(ex.image(b.images), txt_tokens, m, b.trajectories, b.lengths).shape == (2, 2)  # plain forward
