"""Glimpses (``reranker.scorer.glimpse``): the camera model against MuJoCo's own rendering, keyframes, crops,
shared-context scoring, and a learning task that only the image can decide."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch
import torch.nn.functional as F

import envs  # noqa: F401 - registers the env ids (and sets MUJOCO_GL before mujoco renders)
from envs.tabletop.catalogue import get_object
from envs.tabletop.scene import HEAD_FOVY, HEAD_POS, HEAD_TARGET, _look_at_xyaxes
from reranker.scorer.camera import PinholeCamera, project_np, unproject_to_plane_np
from reranker.scorer.config import CameraConfig, GlimpseConfig, load_config
from reranker.scorer.data import SYNTHETIC_CAMERA, SyntheticAlignmentDataset
from reranker.scorer.glimpse import GlimpseEncoder, crop_grid, keyframe_indices

from .test_scorer_helpers import TINY


def _marker_scene(points: np.ndarray, cam: CameraConfig, size: tuple[int, int]) -> mujoco.MjModel:
    """A scene of the camera and one sphere per point, each about 3 pixels in radius."""
    depth = (points - np.asarray(cam.pos)) @ (np.asarray(cam.target) - np.asarray(cam.pos))
    depth /= np.linalg.norm(np.asarray(cam.target) - np.asarray(cam.pos))
    radius = 3.0 * 2 * depth * np.tan(np.deg2rad(cam.fovy_deg) / 2) / size[0]  # [m]
    spec = mujoco.MjSpec()
    spec.visual.global_.offwidth, spec.visual.global_.offheight = size[1], size[0]
    wb = spec.worldbody
    wb.add_camera(name="cam", pos=list(cam.pos), fovy=cam.fovy_deg,
                  xyaxes=list(_look_at_xyaxes(cam.pos, cam.target, cam.up)))
    for k, p in enumerate(points):
        wb.add_geom(name=f"m{k}", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius[k], 0, 0], pos=list(p))
    return spec.compile()


@pytest.mark.parametrize("cam, size", [(CameraConfig(), (224, 224)), (CameraConfig(), (120, 200)),
                                       (SYNTHETIC_CAMERA, (64, 64))])
def test_projection_matches_mujocos_rendering(cam, size):
    """Small spheres rendered by MuJoCo (segmentation): each one's pixel centroid is where ``project_np``
    (and the torch camera) puts its centre, within half a pixel."""
    H, W = size
    rng = np.random.default_rng(0)
    grid = np.stack(np.meshgrid(np.linspace(0.1, 0.9, 6), np.linspace(0.1, 0.9, 5)), -1).reshape(-1, 2)
    uv_true = grid + rng.uniform(-0.03, 0.03, grid.shape)  # 30 markers that do not overlap
    pts = unproject_to_plane_np(cam, uv_true, rng.uniform(-0.05, 0.25), aspect=W / H)
    model = _marker_scene(pts, cam, size)
    with mujoco.Renderer(model, H, W) as r:
        r.enable_segmentation_rendering()
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        r.update_scene(data, camera="cam")
        seg = r.render()[..., 0]  # (H, W) geom id, -1 for background
    uv, front = project_np(cam, pts, aspect=W / H)
    assert front.all()
    np.testing.assert_allclose(uv, uv_true, atol=1e-9)  # unproject inverts project
    rows, cols = np.mgrid[0:H, 0:W]
    seen = 0
    for k in range(len(pts)):
        m = seg == model.geom(f"m{k}").id
        centroid = np.array([(cols[m] + 0.5).mean() / W, (rows[m] + 0.5).mean() / H])
        np.testing.assert_allclose(centroid, uv[k], atol=0.5 / min(H, W))
        seen += 1
    assert seen == len(pts)
    torch_uv, torch_front = PinholeCamera(cam)(torch.tensor(pts, dtype=torch.float32), W / H)
    np.testing.assert_allclose(torch_uv.numpy(), uv, atol=1e-5)
    assert torch_front.all()


def test_default_camera_is_the_env_head_camera_and_points_behind_are_not_in_front():
    cam = CameraConfig()
    assert (cam.pos, cam.target, cam.fovy_deg) == (HEAD_POS, HEAD_TARGET, HEAD_FOVY)
    behind = 2 * np.asarray(cam.pos) - np.asarray(cam.target)
    assert not project_np(cam, behind[None])[1][0]
    with pytest.raises(Exception, match="parallel"):
        CameraConfig(pos=(0, 0, 1), target=(0, 0, 0), up=(0, 0, 1))


def test_keyframes_follow_the_gripper_column():
    T = 10
    x = torch.zeros(4, T, 8)
    x[..., 2] = torch.linspace(0.3, 0.1, T)
    x[0, 4:7, 7] = 1.0  # closes at 4, opens at 7
    x[1, 3:, 7] = 1.0  # closes at 3, never opens
    x[2, :, 2] = torch.tensor([0.3, 0.2, 0.05, 0.1, 0.2, 0.3, 0.3, 0.3, 0.3, 0.3])  # never closes: lowest is 2
    x[3, :, 7] = 1.0  # closed throughout (a push), 6 real waypoints
    lengths = torch.tensor([10, 10, 10, 6])
    idx = keyframe_indices(x, lengths, ("grasp", "release", "end"))
    assert idx.tolist() == [[4, 7, 9], [3, 9, 9], [2, 9, 9], [0, 5, 5]]
    assert keyframe_indices(x, lengths, ("end", "grasp")).tolist() == [[9, 4], [9, 3], [9, 2], [5, 0]]


def test_contact_is_the_grasp_or_the_middle_of_a_push():
    """``contact_span``: a pick closes at its lowest waypoint (the grasp, twice); a push closes in the air and
    pushes along its lowest stretch (its first and last waypoints, the point their mean); a gripper closed
    before the motion that acts is not the contact; padding is never part of the stretch."""
    from reranker.scorer.glimpse import contact_span

    T = 16
    x = torch.zeros(4, T, 8)
    x[0, :, 2] = torch.tensor([0.3, 0.2, 0.1, 0.05, 0.05, 0.05, 0.1, 0.2] + [0.3] * 8)  # pick: closes at 4, lifts
    x[0, 4:, 7] = 1.0
    push_z = [0.15, 0.15, 0.1, 0.05, 0.025, 0.025, 0.025, 0.025, 0.025, 0.08, 0.15]
    x[1, :11, 2] = torch.tensor(push_z)  # push: closes at 1 in the air, pushes along 4-8 (x 0.40 -> 0.48)
    x[1, 1:11, 7] = 1.0
    x[1, :11, 0] = torch.tensor([0.4] * 4 + [0.40, 0.42, 0.44, 0.46, 0.48] + [0.48] * 2)
    x[2] = x[1]
    x[2, 0, 7] = 1.0  # closed at the start, opens at 1, closes again at 2 in the air and pushes
    x[2, 1, 7] = 0.0
    x[3, :, 2] = torch.linspace(0.3, 0.1, T)  # never closes: the lowest real waypoint (9 of 10)
    lengths = torch.tensor([16, 11, 11, 10])
    first, last = contact_span(x, lengths)
    assert first.tolist() == [4, 4, 4, 9] and last.tolist() == [4, 8, 8, 9]
    g = GlimpseEncoder(GlimpseConfig(enabled=True, keyframes=("grasp", "contact")), 8)
    p = g.points(x, lengths)  # (4, 2, 3)
    assert p[1, 1].tolist() == pytest.approx([0.44, 0.0, 0.025]) and p[1, 0, 2] == pytest.approx(0.15)
    assert p[2, 0, 2] == pytest.approx(0.15) and p[2, 1, 0] == pytest.approx(0.44)  # grasp: the start, closed
    assert torch.equal(p[0, 0], p[0, 1])  # a pick: contact is the grasp


def test_a_glimpse_centred_on_an_object_shows_that_object():
    """Crop at each object's centre projected with the default camera: the window's centre has the colour
    MuJoCo rendered the object with (the geometry of projection and ``crop_grid`` together)."""
    env = gym.make("TabletopPanda-v0").unwrapped
    obs, _ = env.reset(seed=4)
    image = obs["pixels"]
    enc = GlimpseEncoder(GlimpseConfig(enabled=True, crop_frac=0.04, patch_px=4), d=8)
    src = enc.prepare(torch.from_numpy(image)[None])
    for o in env.objects:
        spec = get_object(o.spec.name)
        top = o.init_pos + np.array([0.0, 0.0, 0.8 * spec.half_height])  # on the visible top face
        uv, _ = enc.camera(torch.tensor(top, dtype=torch.float32)[None, None], enc.aspect)
        w = enc.windows(src, uv)[0, 0]  # (3, p, p) in [-1, 1]
        rgb = ((w.mean((1, 2)) + 1) * 127.5).numpy()
        want = 255 * np.asarray(spec.rgba[:3])
        assert np.abs(rgb - want).max() < 90, (o.spec.name, rgb, want)  # shading, but the object's hue
    env.close()


def test_crop_grid_centres_and_scales():
    g = crop_grid(torch.tensor([[0.5, 0.25]]), crop_frac=0.2, patch=4, aspect=2.0)  # (1, 4, 4, 2)
    assert g.shape == (1, 4, 4, 2)
    centre = g.mean((1, 2))[0]
    np.testing.assert_allclose(centre.numpy(), [0.0, -0.5], atol=1e-6)  # x = 2 col - 1, y = 2 row - 1
    span_x = (g[0, 0, -1, 0] - g[0, 0, 0, 0]).item() / 2 * 4 / 3  # width fraction covered
    span_y = (g[0, -1, 0, 1] - g[0, 0, 0, 1]).item() / 2 * 4 / 3
    np.testing.assert_allclose([span_x, span_y], [0.1, 0.2], atol=1e-6)  # square on screen: 0.2 H = 0.1 W


def _glimpse_cfg(**over):
    cam = SYNTHETIC_CAMERA
    glimpse = {"enabled": True, "source_size": [64, 64], "crop_frac": 0.16, "patch_px": 12, "channels": [16, 32],
               "camera": {"pos": list(cam.pos), "target": list(cam.target), "fovy_deg": cam.fovy_deg,
                          "up": list(cam.up)}}
    from reranker.scorer.config import _deep_merge

    return load_config(TINY, _deep_merge({"model": {"glimpse": glimpse}, "encoders": {"image_size": [32, 32]}}, over))


def test_glimpse_scoring_is_shared_context_and_masks_what_it_cannot_see():
    from reranker.scorer.model import PMAPModel, PMAPScorer, build_extractor, feature_spec

    cfg = _glimpse_cfg()
    ex = build_extractor(cfg)
    model = PMAPModel(cfg, feature_spec(cfg, ex), seed=0)
    scorer = PMAPScorer(model, ex)
    ds = SyntheticAlignmentDataset(6, seed=3, image_size=(64, 64))
    cands = [ds[i].trajectory for i in range(6)]
    p_all = scorer.score(ds[0].image, ds[0].instruction, cands)
    p_one = np.array([scorer.score(ds[0].image, ds[0].instruction, [c])[0] for c in cands])
    np.testing.assert_allclose(p_all, p_one, atol=2e-6)
    # training-style forward (one context per sample) equals the shared-context scoring
    from reranker.scorer.data import collate

    b = collate([dataclasses.replace(ds[0], trajectory=c) for c in cands], (64, 64))
    with torch.no_grad():
        p_fwd = torch.softmax(model.eval()(*ex.model_inputs(b, "cpu")), -1)[:, 1].numpy()
    np.testing.assert_allclose(p_fwd, p_all, atol=2e-6)
    from reranker.scorer.train import ResizeCache

    b.encoder_images = ResizeCache((32, 32)).get(list(range(6)), b.images)  # the trainer's cached resize
    with torch.no_grad():
        p_cached = torch.softmax(model(*ex.model_inputs(b, "cpu")), -1)[:, 1].numpy()
    np.testing.assert_array_equal(p_cached, p_fwd)
    # a trajectory whose keyframes lie outside the image: its glimpses are masked, the score stays finite
    far = cands[0].copy()
    far[:, 1] += 5.0
    ctx = scorer.context(ds[0].image, ds[0].instruction)
    _, vis, _, _ = model.glimpse(ctx.glimpse_source, torch.tensor(np.stack([far, cands[0]]), dtype=torch.float32),
                              torch.tensor([len(far)] * 2))
    assert not vis[0].any() and vis[1].all()
    assert np.isfinite(scorer.score(ds[0].image, ds[0].instruction, [far])).all()
    # the image matters through the glimpses: another image, another score
    assert np.abs(scorer.score(ds[1].image, ds[0].instruction, cands) - p_all).max() > 1e-4
    with pytest.raises(Exception, match="64x64"):
        scorer.score(ds[0].image[:32, :32], ds[0].instruction, cands)


@pytest.fixture(scope="module")
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _train_and_test(tmp_path, *, shuffle: bool, epochs: int):
    from reranker.scorer.evaluate import input_reliance
    from reranker.scorer.model import PMAPScorer
    from reranker.scorer.train import train

    task = {"image_size": (64, 64), "n_objects": 2, "T_range": (16, 32), "wrong_object_frac": 1.0}
    cfg = _glimpse_cfg(train={"epochs": epochs, "lr_schedule": "cosine"})
    tr = SyntheticAlignmentDataset(1500, seed=0, shuffle_labels=shuffle, **task)
    va = SyntheticAlignmentDataset(300, seed=1, shuffle_labels=shuffle, **task)
    te = SyntheticAlignmentDataset(400, seed=2, **task)  # true labels
    res = train(cfg, tr, va, tmp_path / ("shuffled" if shuffle else "real"), progress=False, log=lambda *a: None)
    sc = PMAPScorer.from_checkpoint(res.best_dir)
    return input_reliance(sc.model, te, sc.extractor, image_size=sc.image_size, variants=["images_shuffled"])


@pytest.mark.slow
def test_glimpses_learn_what_only_the_image_decides_and_shuffled_labels_do_not(tmp_path, one_thread):
    """Two blocks of different colours, the instruction names one, every negative goes to the other block:
    trajectory and text alone are at chance. The glimpse model learns it and loses it when the images are
    shuffled; trained on shuffled labels it stays at chance."""
    real = _train_and_test(tmp_path, shuffle=False, epochs=12)
    assert real["accuracy"] >= 0.9, real
    assert real["images_shuffled"]["drop"] >= 0.3, real
    control = _train_and_test(tmp_path, shuffle=True, epochs=3)
    assert control["accuracy"] <= 0.65, control


def test_attribute_targets_name_the_object_under_each_glimpse():
    from reranker.scorer.attributes import IGNORE, attribute_targets
    from reranker.scorer.camera import project_np
    from reranker.scorer.config import AttributeConfig

    g, a = GlimpseConfig(enabled=True), AttributeConfig(enabled=True)
    meta = {"objects_xyz": "coke can=0.55,0.10,0.055;blue plate=0.45,-0.15,0.006",
            "objects_attr": "coke can=red,can;blue plate=blue,receptacle", "target": "coke can"}
    can, _ = project_np(g.camera, np.array([[0.55, 0.10, 0.055]]))
    plate, _ = project_np(g.camera, np.array([[0.45, -0.15, 0.006]]))
    uv = torch.tensor(np.stack([np.r_[can[0] + 0.01], np.r_[plate[0]], [0.02, 0.02]])[None], dtype=torch.float32)
    meta["reference"] = "blue plate"
    g_col, g_cat, t_col, t_cat = attribute_targets([meta, {}], torch.cat([uv, uv]), a, g)
    red, blue, none = a.colours.index("red"), a.colours.index("blue"), len(a.colours)
    assert g_col[0].tolist() == [red, blue, none]
    assert g_cat[0].tolist() == [a.categories.index("can"), a.categories.index("receptacle"), len(a.categories)]
    assert t_col[0].tolist() == [red, blue]
    assert t_cat[0].tolist() == [a.categories.index(c) for c in ("can", "receptacle")]
    assert (g_col[1] == IGNORE).all() and (t_col[1] == IGNORE).all()  # a sample that records no objects


def test_attribute_agreement_starts_switched_off_and_measures_agreement():
    from reranker.scorer.model import PMAPModel, build_extractor, feature_spec

    cfg = _glimpse_cfg(model={"attributes": {"enabled": True}})
    ex = build_extractor(cfg)
    model = PMAPModel(cfg, feature_spec(cfg, ex), seed=0).eval()
    ds = SyntheticAlignmentDataset(4, seed=3, image_size=(64, 64))
    from reranker.scorer.data import collate

    b = collate([ds[i] for i in range(4)], (64, 64))
    with torch.no_grad():
        logits, aux = model(*ex.model_inputs(b, "cpu"), with_aux=True)
        ctx = model.encode_context(*ex.model_inputs(b, "cpu")[:3], raw_image=b.images)
        h, mask, _ = model.trajectory_tokens(ctx, b.trajectories, b.lengths)
        torch.testing.assert_close(logits, model.tci(ctx, h, mask))  # the gate starts at zero
    heads = model.attributes
    C = len(cfg.model.attributes.colours)
    sure = torch.full((1, 3, C + 1), -20.0)
    sure[0, :, 0] = 20.0  # every glimpse: colour 0
    text_same, text_other = torch.full((1, C), -20.0), torch.full((1, C), -20.0)
    text_same[0, 0], text_other[0, 1] = 20.0, 20.0
    vis = torch.ones(1, 3, dtype=torch.bool)
    a_same = heads.agreement(sure, sure[..., :6], text_same, text_same[:, :5], vis)
    a_other = heads.agreement(sure, sure[..., :6], text_other, text_other[:, :5], vis)
    assert a_same.abs().max() < 1e-6 and (a_other < -9).all()  # log 1 vs the floor log 1e-4
    assert (heads.agreement(sure, sure[..., :6], text_other, text_other[:, :5], ~vis) == 0).all()  # unseen glimpse


def test_colour_invariant_training_permutes_the_main_path_and_not_the_colour_head():
    from reranker.scorer.data import collate
    from reranker.scorer.model import PMAPModel, build_extractor, feature_spec, permute_channels, random_channel_orders

    torch.manual_seed(0)
    order, inverse = random_channel_orders(64, "cpu")
    assert len({tuple(o) for o in order.tolist()}) == 6  # every order is drawn
    x = torch.randint(0, 256, (64, 5, 4, 3), dtype=torch.uint8)
    swapped = permute_channels(x, order)
    assert torch.equal(permute_channels(swapped, inverse), x)
    assert torch.equal(swapped[..., 0], torch.gather(x, 3, order[:, None, None, :1].expand(64, 5, 4, 1))[..., 0])

    cfg = _glimpse_cfg(model={"attributes": {"enabled": True, "colour_invariant": True}})
    ex = build_extractor(cfg)
    model = PMAPModel(cfg, feature_spec(cfg, ex), seed=0)
    ds = SyntheticAlignmentDataset(6, seed=3, image_size=(64, 64))
    b = collate([ds[i] for i in range(6)], (64, 64))
    inputs = ex.model_inputs(b, "cpu")
    seen = {}
    glimpse_forward, heads_forward = model.glimpse.forward, model.attributes.glimpse_heads
    model.glimpse.forward = lambda src, *a: (seen.setdefault("source", src), glimpse_forward(src, *a))[1]
    model.attributes.glimpse_heads = lambda h, w: (seen.setdefault("windows", w), heads_forward(h, w))[1]
    model.train()
    torch.manual_seed(1)
    logits, aux = model(*inputs, with_aux=True)
    true_source = model.glimpse.prepare(b.images)
    assert not torch.equal(seen["source"], true_source)  # the main path saw permuted colours...
    assert sorted(seen["source"].sum((2, 3)).flatten().tolist()) == pytest.approx(
        sorted(true_source.sum((2, 3)).flatten().tolist()), rel=1e-5)  # ...of the same image (channels reordered)
    _, _, uv, w_true = glimpse_forward(true_source, b.trajectories, b.lengths)
    torch.testing.assert_close(seen["windows"], w_true)  # the colour head reads the true colours
    assert torch.isfinite(logits).all() and aux["glimpse_colour"].shape[-1] == len(cfg.model.attributes.colours) + 1
    seen.clear()
    model.eval()
    with torch.no_grad():
        model(*inputs)
    assert torch.equal(seen["source"], true_source)  # no permutation outside training


def test_colour_words_name_the_colour_of_a_combination_never_trained(tmp_path):
    """``text_colour: words``: the text heads' colour is the attended tokens' similarity to the colour words, so a
    colour learned on other nouns names it on a new one ("blue block" when only blue cans were seen), in its role
    (target or reference); the prototypes are part of the weights, and a model without them refuses to run."""
    from reranker.errors import InvalidInputError
    from reranker.scorer.attributes import word_prototypes
    from reranker.scorer.model import PMAPModel, build_extractor, feature_spec

    cfg = _glimpse_cfg(model={"attributes": {"enabled": True, "text_colour": "words"}})
    ex = build_extractor(cfg)
    model = PMAPModel(cfg, feature_spec(cfg, ex), seed=0)
    colours = cfg.model.attributes.colours
    heads = model.attributes
    tok, mask = ex.text(["put the blue block on the red plate"])
    with pytest.raises(InvalidInputError, match="never set"):
        heads.text_heads(model.txt_norm(model.txt_proj(tok)), mask, tok)
    heads.set_colour_prototypes(word_prototypes(ex.text_encoder.encode, colours))

    nouns = ("block", "can", "ball", "cube")
    train, held = [], []
    for i, a in enumerate(colours):
        for j, b in enumerate(colours):
            if a != b:
                for n in nouns:
                    (held if (n == "block" and a == "blue") or (i + j) % 5 == 0 else train).append((a, b, n))

    def batch(rows):
        tok, mask = ex.text([f"put the {a} {n} on the {b} plate" for a, b, n in rows])
        return tok, mask, torch.tensor([colours.index(a) for a, _, _ in rows]), torch.tensor(
            [colours.index(b) for _, b, _ in rows])

    tr, te = batch(train), batch(held)
    opt = torch.optim.Adam(list(heads.parameters()) + list(model.txt_proj.parameters()), lr=3e-2)
    for _ in range(150):
        (col, _), (ref, _) = heads.text_heads(model.txt_norm(model.txt_proj(tr[0])), tr[1], tr[0])
        loss = F.cross_entropy(col, tr[2]) + F.cross_entropy(ref, tr[3])
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        (col, _), (ref, _) = heads.text_heads(model.txt_norm(model.txt_proj(te[0])), te[1], te[0])
    assert (col.argmax(-1) == te[2]).float().mean() >= 0.95 and (ref.argmax(-1) == te[3]).float().mean() >= 0.95
    blue_blocks = [k for k, (a, _, n) in enumerate(held) if a == "blue" and n == "block"]
    assert (col.argmax(-1)[blue_blocks] == colours.index("blue")).all()

    state = model.state_dict()
    assert torch.equal(state["attributes.colour_prototypes"], heads.colour_prototypes)
    from reranker.scorer.checkpoint import save_checkpoint
    from reranker.scorer.model import load_model

    save_checkpoint(tmp_path / "ckpt", model, cfg)  # the 0-d colour scale included
    _, build = load_model(tmp_path / "ckpt")
    again = build(feature_spec(cfg, ex))
    torch.testing.assert_close(again.attributes.colour_prototypes, heads.colour_prototypes)
    torch.testing.assert_close(again.attributes.colour_scale, heads.colour_scale)


def test_category_nouns_name_the_category_of_a_combination_never_trained(tmp_path):
    """``text_category: words``: the target's category is the attended tokens' similarity to each category's nouns,
    so a category seen only with other colours is named with a new one ("green can" when green was trained on
    blocks only, as the held-out 7up can written "green 7up can"); the prototypes are saved with the weights,
    and a model without them refuses to run."""
    from reranker.errors import InvalidInputError
    from reranker.scorer.checkpoint import save_checkpoint
    from reranker.scorer.model import PMAPModel, build_extractor, feature_spec, load_model

    cfg = _glimpse_cfg(model={"attributes": {"enabled": True, "text_colour": "words", "text_category": "words"}})
    ex = build_extractor(cfg)
    model = PMAPModel(cfg, feature_spec(cfg, ex), seed=0)
    heads = model.attributes
    cats = cfg.model.attributes.categories
    tok, mask = ex.text(["put the green can on the red plate"])
    with pytest.raises(InvalidInputError, match="never set"):
        heads.text_heads(model.txt_norm(model.txt_proj(tok)), mask, tok)
    heads.set_prototypes(ex.text_encoder.encode)
    assert heads.category_prototypes.shape[0] == sum(len(v) for v in cfg.model.attributes.category_words.values())

    nouns = {"block": "block", "can": "can", "bottle": "bottle", "fruit": "apple", "receptacle": "bowl"}
    colours = ("red", "green", "blue", "yellow")
    train, held = [], []
    for c in colours:
        for k, n in nouns.items():
            (held if (c == "green" and k != "block") else train).append((c, k, n))  # green: blocks only

    def batch(rows):
        tok, mask = ex.text([f"move the {c} {n} next to the {n2}" for c, _, n in rows for n2 in ("tray", "plate")])
        return tok, mask, torch.tensor([cats.index(k) for _, k, _ in rows for _ in range(2)])

    tr, te = batch(train * 4), batch(held)
    opt = torch.optim.Adam(list(heads.parameters()) + list(model.txt_proj.parameters()), lr=3e-2)
    for _ in range(100):
        (_, cat), _ = heads.text_heads(model.txt_norm(model.txt_proj(tr[0])), tr[1], tr[0])
        loss = F.cross_entropy(cat, tr[2])
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        (_, cat), (_, ref) = heads.text_heads(model.txt_norm(model.txt_proj(te[0])), te[1], te[0])
    assert (cat.argmax(-1) == te[2]).float().mean() >= 0.95
    assert (cat.argmax(-1)[te[2] == cats.index("can")] == cats.index("can")).all()  # "green can" is a can

    save_checkpoint(tmp_path / "ckpt", model, cfg)
    _, build = load_model(tmp_path / "ckpt")
    again = build(feature_spec(cfg, ex))
    torch.testing.assert_close(again.attributes.category_prototypes, heads.category_prototypes)
    torch.testing.assert_close(again.attributes.category_scale, heads.category_scale)


def test_category_words_must_cover_the_categories():
    from reranker.errors import InvalidInputError

    with pytest.raises(InvalidInputError, match="category_words must name the nouns of every category"):
        _glimpse_cfg(model={"attributes": {"enabled": True, "text_category": "words",
                                           "category_words": {"block": ["block"]}}})
    cfg = _glimpse_cfg(model={"attributes": {"enabled": True, "text_category": "words", "category_words": {
        "block": "cube", "can": ["can", "tin"], "bottle": ["bottle"], "fruit": ["fruit"], "receptacle": ["bowl"]}}})
    assert cfg.model.attributes.category_words["block"] == ("cube",)  # a single noun may be written bare


def _shape_windows(colour: tuple[float, float, float], shape: str, p: int, shift: int = 0) -> torch.Tensor:
    """A (3, p, p) window in [-1, 1]: a grey table with one object of ``colour`` (RGB in [0, 1]) drawn as a
    ``square``, a ``disc`` or an ``L`` near the centre."""
    yy, xx = torch.meshgrid(torch.arange(p, dtype=torch.float32), torch.arange(p, dtype=torch.float32), indexing="ij")
    c = (p - 1) / 2 + shift
    if shape == "square":
        m = ((yy - c).abs() <= p / 6) & ((xx - c).abs() <= p / 6)
    elif shape == "disc":
        m = (yy - c) ** 2 + (xx - c) ** 2 <= (p / 5) ** 2
    else:  # an L: not symmetric under transposition's partner, a flip
        m = (((yy - c).abs() <= p / 5) & ((xx - c + p / 8).abs() <= p / 16)) | (
            ((yy - c - p / 8).abs() <= p / 16) & ((xx - c).abs() <= p / 5))
    img = torch.full((3, p, p), 0.55)
    img[:, m] = torch.tensor(colour)[:, None]
    return img * 2 - 1


def test_pixel_colour_has_no_shape_to_learn():
    """``glimpse_colour: pixels``: the colour head is a bag of centre-weighted pixels, so a window's colour logits
    do not change when its object is mirrored or rotated about the centre, and a colour trained on squares only
    (blue) is named on a disc; a CNN head, the "cnn" option, is not bound to either."""
    from reranker.scorer.attributes import PixelColour

    torch.manual_seed(0)
    p = 12
    head = PixelColour(4, p)  # red, green, blue, none
    w = _shape_windows((0.1, 0.2, 0.9), "L", p)[None]
    with torch.no_grad():
        out = head(w)
        for t in (w.flip(-1), w.flip(-2), w.transpose(-1, -2), w.rot90(1, (-2, -1))):
            torch.testing.assert_close(head(t), out, atol=1e-5, rtol=1e-5)

    rgb = {"red": (0.9, 0.1, 0.1), "green": (0.1, 0.8, 0.2), "blue": (0.1, 0.2, 0.9)}
    rows = [(c, s, d) for c in rgb for s in ("square", "disc") for d in (-1, 0, 1) if not (c == "blue" and s == "disc")]
    x = torch.stack([_shape_windows(rgb[c], s, p, d) for c, s, d in rows] + [torch.full((3, p, p), 0.1)] * 3)
    y = torch.tensor([list(rgb).index(c) for c, _, _ in rows] + [3] * 3)
    opt = torch.optim.Adam(head.parameters(), lr=1e-2)
    for _ in range(150):
        loss = F.cross_entropy(head(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        held = head(torch.stack([_shape_windows(rgb["blue"], "disc", p, d) for d in (-1, 0, 1)]))
    assert (held.argmax(-1) == list(rgb).index("blue")).all()


def test_own_head_gradients_keep_the_classifier_out_of_the_heads():
    """``head_gradients: own``: the same logits as ``joint``, but the classifier's loss does not reach the
    attribute heads' parameters (they learn from their own targets only), while it still trains the gate."""
    from reranker.scorer.model import PMAPModel, build_extractor, feature_spec

    grads = {}
    for mode in ("joint", "own"):
        cfg = _glimpse_cfg(model={"attributes": {"enabled": True, "text_colour": "words", "text_category": "words",
                                                 "glimpse_colour": "pixels", "head_gradients": mode}})
        ex = build_extractor(cfg)
        model = PMAPModel(cfg, feature_spec(cfg, ex), seed=0)
        model.attributes.set_prototypes(ex.text_encoder.encode)
        with torch.no_grad():
            model.attributes.gate.weight.fill_(0.5)  # a gate that reads the agreement
        from reranker.scorer.data import collate

        ds = SyntheticAlignmentDataset(6, seed=3, image_size=(64, 64))
        b = collate([ds[i] for i in range(6)], (64, 64))
        model.eval()  # no dropout: the two modes' logits comparable
        logits, _ = model(*ex.model_inputs(b, "cpu"), with_aux=True)
        F.cross_entropy(logits, b.labels).backward()
        grads[mode] = (logits.detach(), {n: p.grad for n, p in model.attributes.named_parameters()})
    torch.testing.assert_close(grads["own"][0], grads["joint"][0])
    for name in ("colour_pixels.out.weight", "shape.0.weight", "glimpse_category.weight", "category_scale"):
        assert grads["joint"][1][name] is not None and grads["joint"][1][name].abs().sum() > 0, name
        g = grads["own"][1][name]
        assert g is None or g.abs().sum() == 0, name
    assert grads["own"][1]["gate.weight"].abs().sum() > 0


def test_footprint_targets_name_the_footprint_and_ignore_a_part_of_an_object():
    """glimpse_targets "footprint": a glimpse on the blue plate off its centre names blue (the nearest rule says
    none); a glimpse beside the can with its rim in the window is ignored (the nearest rule says red); far from
    everything is none under both; without a recorded radius an object is a point."""
    from reranker.scorer.attributes import IGNORE, attribute_targets
    from reranker.scorer.camera import project_np
    from reranker.scorer.config import AttributeConfig

    g = GlimpseConfig(enabled=True, crop_frac=0.12)
    can, plate = np.array([0.55, 0.10, 0.055]), np.array([0.45, -0.15, 0.006])
    meta = {"objects_xyz": "coke can=0.55,0.10,0.055;blue plate=0.45,-0.15,0.006",
            "objects_attr": "coke can=red,can;blue plate=blue,receptacle", "target": "coke can",
            "objects_radius": "coke can=0.03;blue plate=0.09"}
    points = np.stack([can + [0.005, 0, 0], plate + [0.08, 0.03, 0], can + [0.05, 0, 0], [0.75, 0.45, 0.0]])
    uv = torch.tensor(project_np(g.camera, points)[0][None], dtype=torch.float32)  # (1, 4, 2)
    red, blue = AttributeConfig().colours.index("red"), AttributeConfig().colours.index("blue")
    none = len(AttributeConfig().colours)
    near = attribute_targets([meta], uv, AttributeConfig(enabled=True), g)[0][0].tolist()
    foot = attribute_targets([meta], uv, AttributeConfig(enabled=True, glimpse_targets="footprint"), g)[0][0].tolist()
    assert near == [red, none, red, none]
    assert foot == [red, blue, IGNORE, none]
    pointlike = {k: v for k, v in meta.items() if k != "objects_radius"}
    foot = attribute_targets([pointlike], uv, AttributeConfig(enabled=True, glimpse_targets="footprint"), g)[0][0]
    assert foot.tolist() == [red, none, IGNORE, none]  # a point: the plate's centre is out of the 2nd window


def test_glimpse_targets_must_be_a_known_rule():
    from reranker.errors import UnknownNameError
    from reranker.scorer.config import AttributeConfig

    with pytest.raises(UnknownNameError, match="glimpse_targets must be one of"):
        AttributeConfig(enabled=True, glimpse_targets="centre")


def test_main_dropout_leaves_some_training_samples_to_the_gate_alone():
    """``attributes.main_dropout``: in training, each sample's logits are the gate's alone with that probability
    (Eq. 10's logits dropped); in evaluation always the sum."""
    from reranker.scorer.data import collate
    from reranker.scorer.model import PMAPModel, build_extractor, feature_spec

    cfg = _glimpse_cfg(model={"attributes": {"enabled": True, "main_dropout": 0.5}})
    ex = build_extractor(cfg)
    model = PMAPModel(cfg, feature_spec(cfg, ex), seed=0)
    with torch.no_grad():
        model.attributes.gate.weight.fill_(0.5)
    ds = SyntheticAlignmentDataset(12, seed=3, image_size=(64, 64))
    b = collate([ds[i] for i in range(12)], (64, 64))
    torch.manual_seed(0)
    with torch.no_grad():
        logits, aux = model.train()(*ex.model_inputs(b, "cpu"), with_aux=True)
        gate = model.attributes.gate(aux["agreement"])
        alone = torch.isclose(logits, gate, atol=1e-6).all(1)
        assert 0 < int(alone.sum()) < 12, alone  # Bernoulli(0.5) over 12 samples, seed 0
        logits, aux = model.eval()(*ex.model_inputs(b, "cpu"), with_aux=True)
        assert not torch.isclose(logits, model.attributes.gate(aux["agreement"]), atol=1e-6).all(1).any()
    from reranker.errors import InvalidInputError

    with pytest.raises(InvalidInputError, match="main_dropout must be in"):
        _glimpse_cfg(model={"attributes": {"enabled": True, "main_dropout": 1.0}})
