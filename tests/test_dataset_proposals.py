"""The base policy's proposals as training samples (``reranker generate-proposals``): labels from the physics,
decisions as ranking groups, resume, disjoint seeds, and the concatenated training split."""

import json

import numpy as np
import pytest

from reranker.dataset.pmap import ConcatPMAP, PMAPLeRobotDataset, load_split
from reranker.dataset.proposals import MIN_SEED, ProposalsConfig, generate_proposals, proposal_seed, selected
from reranker.dataset.worker import scene_seed
from reranker.errors import InvalidInputError, ResumeError, UnknownNameError

TINY = ProposalsConfig(scenes=2, candidates_per_scene=6, instructions_per_scene=2, other_family_instructions=1,
                       workers=1, base_seed=5)
PER_SCENE = TINY.instructions_per_scene + TINY.other_family_instructions  # instructions kept per scene


@pytest.fixture(scope="module")
def proposals(tmp_path_factory):
    out = tmp_path_factory.mktemp("proposals")
    return out, generate_proposals(TINY, out, progress=False)


def test_samples_are_the_scenes_decisions_labelled_by_what_was_picked(proposals):
    from reranker.dataset.generate import SceneCache

    out, summary = proposals
    ds = PMAPLeRobotDataset(out / "train")
    recs = [SceneCache(out / ".work").load(i) for i in range(TINY.scenes)]
    assert summary["scenes"] == sum(r.status == "ok" for r in recs) == 2
    # every candidate under its scene's own instruction, one other pick-up instruction and one of another verb
    assert len(ds) == summary["samples"] == 2 * TINY.candidates_per_scene * PER_SCENE
    assert int(ds.labels.sum()) == summary["positives"]
    i, families = 0, []
    for r in recs:
        assert r.seed >= MIN_SEED and r.task_family == "pick_up"
        assert not {o["name"] for o in r.objects} & set(TINY.heldout_objects)
        for k, j in selected(r, TINY):
            s, c = ds[i], r.candidates[k]
            assert s.metadata["candidate_family"] == "base_policy" and s.metadata["scene_seed"] == str(r.seed)
            np.testing.assert_array_equal(s.trajectory, c.trajectory)
            if j is None:
                assert (s.instruction, s.label, s.metadata["target"]) == (r.instruction, c.label, r.target)
            else:
                h = c.hindsight[j]
                assert (s.instruction, s.label, s.metadata["target"]) == (h["instruction"], h["label"], h["target"])
                assert h["instruction"] != r.instruction
                if h["task_family"] == "pick_up":  # another object: one execution picks up at most one
                    assert h["target"] != r.target and not (h["label"] and c.label)
            families.append(s.metadata["task_family"])
            if c.failure_reason in ("infeasible", "blocked"):
                assert s.label == 0
            i += 1
    assert families.count("pick_up") == 2 * TINY.candidates_per_scene * TINY.instructions_per_scene
    assert summary["samples_under_another_verb"] == len(families) - families.count("pick_up") > 0
    # a target-first base proposes for the objects in turn: the candidates name the object they were made for
    names = [c.info["object_name"] for r in recs for c in r.candidates]
    assert len(set(names)) > 2
    groups = ds.ranking_groups()  # one decision = one scene and one instruction, all its candidates
    assert len(set(groups)) == summary["groups"] == 2 * PER_SCENE
    assert all(groups.count(g) == TINY.candidates_per_scene for g in set(groups))


def test_resume_reuses_the_scenes_and_refuses_another_config(proposals, tmp_path):
    out, summary = proposals
    before = (out / ".work" / "scenes" / "0000000.npz").stat().st_mtime_ns
    again = generate_proposals(TINY, out, progress=False)  # every scene cached: nothing simulated again
    assert again == summary
    assert (out / ".work" / "scenes" / "0000000.npz").stat().st_mtime_ns == before
    with pytest.raises(ResumeError, match="candidates_per_scene"):
        generate_proposals(TINY.replace(candidates_per_scene=4), out, progress=False)


def test_a_later_decision_is_taken_after_a_wrong_pick_and_labelled_from_there(tmp_path):
    """``later_decision_share``: the scene is decided after one proposal for another object than the instruction's
    ran from the reset; the record's image and joints are that state's, every candidate was proposed and executed
    from there (its labels the physics' from there), and the card counts those scenes."""
    import gymnasium as gym

    import envs  # noqa: F401
    from reranker.dataset.generate import SceneCache
    from reranker.dataset.proposals import ProposalWorker

    cfg = TINY.replace(scenes=1, later_decision_share=1.0, base_seed=7)
    summary = generate_proposals(cfg, tmp_path, progress=False)
    rec = SceneCache(tmp_path / ".work").load(0)
    assert rec.status == "ok" and {c.info["decision"] for c in rec.candidates} == {2}
    assert summary["scenes_decided_after_a_wrong_pick"] == 1 and summary["their_samples"] == summary["samples"] > 0
    assert summary["their_positives"] == summary["positives"]
    env = gym.make("TabletopPanda-v0", task_family="pick_up", template_groups=cfg.template_groups,
                   objects=tuple(ProposalWorker.seen_objects(cfg)), same_category_share=cfg.same_category_share)
    obs, _ = env.reset(seed=rec.seed)
    assert env.unwrapped.current_task.instruction == rec.instruction
    moved = np.abs(rec.q_start[:7] - obs["agent_pos"][:7]).max()
    assert moved > 0.05, moved  # the arm is where the first proposal left it, not at the reset pose
    assert np.abs(rec.image.astype(int) - obs["pixels"].astype(int)).mean() > 1.0  # and the image is that state's
    env.close()
    assert "decided later" in (tmp_path / "train" / "README.md").read_text()
    with pytest.raises(InvalidInputError, match="later_decision_share"):
        ProposalsConfig(later_decision_share=1.5)


def test_seeds_below_the_evaluations_are_skipped():
    low = next(i for i in range(200_000) if scene_seed(TINY.base_seed, i) < MIN_SEED)
    assert proposal_seed(TINY, low) is None
    assert proposal_seed(TINY, 0) == scene_seed(TINY.base_seed, 0) >= MIN_SEED
    with pytest.raises(InvalidInputError, match="scenes"):
        ProposalsConfig(scenes=0)
    with pytest.raises(UnknownNameError, match="sprite can.*valid"):
        ProposalsConfig(heldout_objects=("sprite can",))
    with pytest.raises(UnknownNameError, match="template_groups"):
        ProposalsConfig(template_groups=("D",))


def test_extra_train_concatenates_the_training_split_only(proposals, tmp_path):
    out, _ = proposals
    own = PMAPLeRobotDataset(out / "train")
    both = load_split("train", (64, 64), root=str(out), extra_train=[str(out)])
    assert isinstance(both, ConcatPMAP) and len(both) == 2 * len(own)
    np.testing.assert_array_equal(both.labels, np.concatenate([own.labels, own.labels]))
    np.testing.assert_array_equal(both[len(own) + 3].trajectory, own[3].trajectory)
    assert both[-1].instruction == own[len(own) - 1].instruction
    groups = both.ranking_groups()  # the same scene numbers in two parts: never one group
    assert len(set(groups)) == 2 * len(set(own.ranking_groups()))
    (tmp_path / "val").symlink_to(out / "train")  # another split: not concatenated
    val = load_split("val", (64, 64), root=str(tmp_path), extra_train=[str(out)])
    assert isinstance(val, PMAPLeRobotDataset) and len(val) == len(own)
    with pytest.raises(InvalidInputError, match="list of folders"):
        load_split("train", (64, 64), root=str(out), extra_train=str(out))
    with pytest.raises(InvalidInputError, match="no split 'train'"):
        load_split("train", (64, 64), root=str(out), extra_train=[str(tmp_path / "nowhere")])
    with pytest.raises(IndexError):
        both[len(both)]
    assert json.loads(groups[0].split(":", 1)[1])  # the part's own key after the prefix


def test_the_model_card_carries_the_extra_training_datas_card(proposals, tmp_path):
    from reranker.commands.model import dataset_card

    out, summary = proposals
    (tmp_path / "README.md").write_text("# the simulated dataset\n")
    text = dataset_card({"root": str(tmp_path), "extra_train": [str(out)]})
    assert text.startswith("# the simulated dataset\n") and f"`{out}` (`data.options.extra_train`)" in text
    assert f"| samples | {summary['samples']} |" in text  # the proposals' own card, with its counts
    assert dataset_card({"root": str(tmp_path)}) == "# the simulated dataset\n"
    assert dataset_card({"root": str(tmp_path / "nowhere"), "extra_train": [str(out)]}) is None
