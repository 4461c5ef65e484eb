"""The tabletop environment: Gymnasium contract, determinism, kinematic parity, tasks."""

import dataclasses

import gymnasium as gym
import mujoco
import numpy as np
import pinocchio as pin
import pytest
from gymnasium.utils.env_checker import check_env

import envs  # noqa: F401  (registers the ids)
from envs.tabletop import tasks
from envs.tabletop.catalogue import CATALOGUE, get_object
from envs.tabletop.env import HOME_Q, MAX_OBJECTS, SLOT, TabletopEnv
from envs.tabletop.scene import ARM_JOINTS, EE_BODY, PANDA_URDF
from reranker.assets import robot_file
from reranker.errors import InvalidInputError, UnknownNameError


@pytest.fixture(scope="module")
def env():
    e = gym.make("TabletopPanda-v0")
    yield e
    e.close()


def test_registered_ids_build_and_pass_check_env():
    for family, env_id in envs.FAMILY_IDS.items():
        e = gym.make(env_id)
        assert e.spec.max_episode_steps == 600
        assert e.unwrapped.task_family == family
        if family is None:
            check_env(e.unwrapped)
        e.close()


def test_observation_and_action_spaces(env):
    obs, info = env.reset(seed=3)
    assert obs["pixels"].shape == (224, 224, 3) and obs["pixels"].dtype == np.uint8
    assert obs["agent_pos"].shape == (8,) and obs["agent_pos"].dtype == np.float32
    assert obs["environment_state"].shape == (MAX_OBJECTS * SLOT,)
    np.testing.assert_allclose(obs["agent_pos"][:7], HOME_Q, atol=1e-3)
    assert obs["agent_pos"][7] == pytest.approx(0.0, abs=0.02)  # gripper open
    n = len(info["objects"])
    assert 3 <= n <= 6
    present = obs["environment_state"].reshape(MAX_OBJECTS, SLOT)[:, 7]
    np.testing.assert_array_equal(present, [1.0] * n + [0.0] * (MAX_OBJECTS - n))
    assert env.unwrapped.task == env.unwrapped.task_description == info["task"]
    assert env.action_space.shape == (8,)
    assert env.metadata["render_fps"] == 50
    frame = env.render()
    assert frame.shape == (240, 320, 3) and frame.std() > 10  # not blank
    assert obs["pixels"].std() > 10


def test_same_seed_same_episode(env):
    a, ia = env.reset(seed=11)
    objs_a = [(o.spec.name, o.init_pos.copy()) for o in env.unwrapped.objects]
    b, ib = env.reset(seed=11)
    objs_b = [(o.spec.name, o.init_pos.copy()) for o in env.unwrapped.objects]
    assert ia["task"] == ib["task"] and ia["objects"] == ib["objects"]
    for (na, pa), (nb, pb) in zip(objs_a, objs_b, strict=True):
        assert na == nb
        np.testing.assert_array_equal(pa, pb)
    np.testing.assert_array_equal(a["pixels"], b["pixels"])
    c, ic = env.reset(seed=12)
    assert (ic["task"], ic["objects"]) != (ia["task"], ia["objects"])


def test_draw_task_is_the_draw_reset_makes_and_leaves_the_env_as_it_is(env):
    """``draw_task(seed)`` (the dataset generator skips unwanted scenes with it) returns the objects and task that
    ``reset(seed=seed)`` then places, and does not touch the physics or the env's own generator."""
    e = env.unwrapped
    for seed in (3, 11, 40, 41):
        env.reset(seed=seed + 1000)
        qpos, state = e.data.qpos.copy(), e.np_random.bit_generator.state
        objects, task = e.draw_task(seed)
        np.testing.assert_array_equal(e.data.qpos, qpos)
        assert e.np_random.bit_generator.state == state
        env.reset(seed=seed)
        assert task.instruction == e.current_task.instruction and task.target == e.current_task.target
        assert [(o.spec.name, o.init_yaw) for o in objects] == [(o.spec.name, o.init_yaw) for o in e.objects]
    for bad in (None, -1, 1.5, True, "3"):
        with pytest.raises(InvalidInputError, match="draw_task needs the non-negative integer seed"):
            e.draw_task(bad)


def test_objects_do_not_overlap_and_rest_on_the_table(env):
    for seed in range(20):
        env.reset(seed=seed)
        objs = env.unwrapped.objects
        for i, a in enumerate(objs):
            assert a.init_pos[2] == pytest.approx(a.spec.half_height, abs=0.004)
            for b in objs[i + 1:]:
                gap = (np.linalg.norm(a.init_pos[:2] - b.init_pos[:2])
                       - a.spec.footprint_radius - b.spec.footprint_radius)
                assert gap > 0.02


def test_pinocchio_and_mujoco_hand_frames_agree():
    """Pinocchio's panda_hand_tcp pose equals MuJoCo's within 1e-6 m / 1e-6 rad on 100 configurations."""
    full = pin.buildModelFromUrdf(str(robot_file(PANDA_URDF)))
    fingers = [full.getJointId(n) for n in ("panda_finger_joint1", "panda_finger_joint2")]
    model = pin.buildReducedModel(full, fingers, pin.neutral(full))
    data = model.createData()
    fid = model.getFrameId(EE_BODY)
    e = TabletopEnv()
    m, d = e.model, e.data
    qadr = [m.joint(n).qposadr[0] for n in ARM_JOINTS]
    rng = np.random.default_rng(0)
    for _ in range(100):
        q = rng.uniform(model.lowerPositionLimit, model.upperPositionLimit)
        d.qpos[qadr] = q
        mujoco.mj_kinematics(m, d)
        pin.framesForwardKinematics(model, data, q)
        oMf = data.oMf[fid]
        b = d.body(EE_BODY)
        assert np.linalg.norm(oMf.translation - b.xpos) < 1e-6
        R_err = oMf.rotation.T @ b.xmat.reshape(3, 3)
        assert np.linalg.norm(pin.log3(R_err)) < 1e-6
    e.close()


def test_at_least_twenty_templates_in_two_groups():
    all_t = [t for ts in tasks.TEMPLATES.values() for t in ts]
    assert len(all_t) >= 20
    assert len({t.template_id for t in all_t}) == len(all_t)
    for fam, ts in tasks.TEMPLATES.items():
        assert {t.group for t in ts} == {"A", "B", "C"}, fam


def test_the_training_only_paraphrases_stay_out_of_the_env_and_away_from_the_held_out_words():
    """Group C (more training templates) is not drawn by the env's default groups, formats with its family's
    words, and uses none of the held-out group's verbs or phrasings (so training on it does not leak group B)."""
    e = TabletopEnv()
    for seed in range(30):
        e.reset(seed=seed)
        assert e.current_task.template_group in ("A", "B")
    e.close()
    def words(group: str) -> set[str]:
        return {w for ts in tasks.TEMPLATES.values() for t in ts if t.group == group
                for w in t.text.replace(",", "").split()}

    b_words = words("B") - words("A")  # the held-out group's own words (drop, set, beside, raise, shove, ...)
    for ts in tasks.TEMPLATES.values():
        for t in ts:
            if t.group == "C":
                assert not set(t.text.split()) & b_words, (t.template_id, set(t.text.split()) & b_words)
                words = {"obj": "red block", "prep": "in", "dest": "bowl", "ref": "apple", "dir": "to the left"}
                assert "{" not in t.text.format(**words)
    e = TabletopEnv(template_groups=("C",))
    e.reset(seed=0)
    assert e.current_task.template_group == "C"
    e.close()


def test_held_out_template_group_is_respected():
    e = TabletopEnv(template_groups=("B",))
    for seed in range(10):
        _, info = e.reset(seed=seed)
        assert e.current_task.template_group == "B"
    e.close()


def test_referring_expressions_disambiguate():
    rng = np.random.default_rng(0)
    objs = [tasks.SceneObject(get_object("coke can"), np.array([0.5, 0.2, 0.055]), 0.0),
            tasks.SceneObject(get_object("pepsi can"), np.array([0.5, -0.2, 0.055]), 0.0),
            tasks.SceneObject(get_object("white bowl"), np.array([0.6, 0.25, 0.025]), 0.0)]
    seen = {tasks._noun_phrase(objs, 0, rng) for _ in range(100)}
    assert ("can", "noun") not in seen
    assert seen <= {("coke can", "name"), ("can next to the bowl", "landmark"), ("can on the left", "side")}
    assert len(seen) >= 2
    bowl = {tasks._noun_phrase(objs, 2, rng) for _ in range(50)}
    assert bowl == {("bowl", "noun"), ("white bowl", "name")}
    task = tasks.realise_task("pick_place", (0, 2, None), objs, rng)
    assert len(task.expressions) == 2 and task.refers_by_identity == all(
        k in tasks.IDENTITY_EXPRESSIONS for k in task.expressions)


def test_bad_configuration_is_rejected():
    with pytest.raises(UnknownNameError, match="unknown task_family 'stack'"):
        TabletopEnv(task_family="stack")
    with pytest.raises(InvalidInputError, match="n_objects"):
        TabletopEnv(n_objects=(4, 9))
    with pytest.raises(UnknownNameError, match="unknown object"):
        get_object("banana")
    e = TabletopEnv()
    e.reset(seed=0)
    with pytest.raises(InvalidInputError, match=r"8 numbers.*got shape \(7,\)"):
        e.step(np.zeros(7))
    with pytest.raises(InvalidInputError, match=r"joint 1 = nan \(valid \[-2.8973, 2.8973\]\)"):
        e.step(np.full(8, np.nan))
    e.close()


def test_catalogue_has_every_kind_of_object():
    cats = {o.category.value for o in CATALOGUE}
    assert cats == {"block", "can", "bottle", "fruit", "receptacle"}
    assert {"7up can", "white bowl", "blue plate", "brown tray", "apple"} <= {o.name for o in CATALOGUE}


def test_hindsight_outcome_equals_rerunning_with_that_task():
    """``outcome_for(task)`` after one execution == ``outcome()`` of the same execution under ``task``."""
    import dataclasses

    from envs.tabletop.tasks import all_tasks, task_options
    from policies.scripted_expert import ScriptedExpert
    from reranker.executor import Executor

    env = gym.make("TabletopPanda-PickUp-v0").unwrapped
    env.reset(seed=3)
    own = env.current_task
    assert (own.target, own.reference, own.direction) in task_options(own.family, env.objects)
    tasks = all_tasks(env.objects, np.random.default_rng(0), env.template_groups)
    assert len({(t.family, t.target, t.reference, t.direction) for t in tasks}) == len(tasks)
    saved = env.save_state()
    plan = ScriptedExpert().plan(env).data
    ex = Executor("panda")
    ex.execute(env, plan)
    assert env.outcome_for(own) == env.outcome()
    hindsight = {t: env.outcome_for(t) for t in tasks}
    assert hindsight[next(t for t in tasks if (t.family, t.target) == ("pick_up", own.target))].success
    others = [t for t in tasks if t.target != own.target][:2] + [t for t in tasks if t.family != own.family][:1]
    for t in others:  # replay the same plan with ``t`` as the episode's task
        env.restore_state({**saved, "task": dataclasses.replace(t)})
        ex.execute(env, plan)
        assert env.outcome() == hindsight[t], t.instruction


def _expert_actions(env, seed: int, family: str = "pick_place") -> np.ndarray:
    from policies.scripted_expert import ScriptedExpert
    from reranker.executor import Executor

    env.task_family = family
    env.reset(seed=seed)
    plan, _ = Executor().plan(ScriptedExpert().plan(env).data, env.joint_positions())
    return np.column_stack([plan.q[1:], plan.gripper[1:]])


def test_batched_control_steps_equal_single_steps():
    """``apply_actions`` (one mujoco.rollout call) reaches the same state and events as K ``apply_action`` calls."""
    import copy

    env = TabletopEnv()
    actions = _expert_actions(env, seed=5)
    env.reset(seed=5)
    saved = env.save_state()
    for a in actions:
        env.apply_action(a)
    qpos, qvel, trackers = env.data.qpos.copy(), env.data.qvel.copy(), copy.deepcopy(env.object_trackers)
    assert env.outcome().success and trackers[env.current_task.target].target_ever_held
    env.restore_state(saved)
    q = np.concatenate([env.apply_actions(actions[:100]), env.apply_actions(actions[100:])])  # two calls chain
    np.testing.assert_array_equal(env.data.qpos, qpos)
    np.testing.assert_array_equal(env.data.qvel, qvel)
    assert [vars(t) for t in env.object_trackers] == [vars(t) for t in trackers]
    assert q.shape == (len(actions), 7) and np.array_equal(q[-1], env.joint_positions())
    with pytest.raises(InvalidInputError, match=r"\(K, 8\)"):
        env.apply_actions(np.zeros((3, 7)))
    with pytest.raises(InvalidInputError, match="finite"):
        env.apply_actions(np.full((2, 8), np.nan))
    env.close()


def test_apply_actions_stop_equals_sending_the_prefix():
    """``stop`` cuts a rollout at step k: the same state and events as sending ``actions[:k + 1]`` only."""
    import copy

    env = TabletopEnv()
    actions = _expert_actions(env, seed=5)
    env.reset(seed=5)
    saved = env.save_state()
    k = 140  # mid-grasp: the events so far differ from the whole plan's
    q_prefix = env.apply_actions(actions[: k + 1])
    qpos, qvel, trackers = env.data.qpos.copy(), env.data.qvel.copy(), copy.deepcopy(env.object_trackers)
    steps = env._steps
    env.restore_state(saved)
    seen = []
    q = env.apply_actions(actions, stop=lambda q_all: seen.append(q_all.shape) or k)
    assert seen == [(len(actions), 7)]
    np.testing.assert_array_equal(q, q_prefix)
    np.testing.assert_array_equal(env.data.qpos, qpos)
    np.testing.assert_array_equal(env.data.qvel, qvel)
    assert [vars(t) for t in env.object_trackers] == [vars(t) for t in trackers] and env._steps == steps
    env.restore_state(saved)
    assert len(env.apply_actions(actions, stop=lambda q_all: None)) == len(actions)
    with pytest.raises(InvalidInputError, match="stop returned"):
        env.apply_actions(actions[:3], stop=lambda q_all: 3)
    env.close()


def test_resting_objects_sleep_and_restore_state_is_independent_of_history():
    """Objects at rest sleep (the arm never does); ``restore_state`` puts the sleeping trees back, so a plan
    run after a restore matches the same plan run straight after the reset, whatever ran in between."""
    env = TabletopEnv()
    actions = _expert_actions(env, seed=5)
    env.reset(seed=5)
    m, d = env.model, env.data
    arm_tree = m.body_treeid[m.body("panda_link1").id]
    objects = [m.body_treeid[env._obj_body[o.spec.name]] for o in env.objects]
    assert (d.tree_asleep[objects] >= 0).all() and d.tree_asleep[arm_tree] < 0  # asleep after settling
    saved = env.save_state()
    env.apply_actions(actions)
    first = d.qpos.copy()
    env.restore_state(saved)
    env.apply_actions(actions[:250])  # carrying the target: it is awake, the others still asleep
    assert (d.tree_asleep[objects] < 0).sum() == 1
    env.restore_state(saved)
    np.testing.assert_array_equal(d.tree_asleep, saved["tree_asleep"])
    env.apply_actions(actions)
    np.testing.assert_array_equal(d.qpos, first)
    env.close()
    awake = TabletopEnv(physics_sleep=False)
    awake.reset(seed=5)
    assert (awake.data.tree_asleep < 0).all()
    awake.close()


def test_event_sensors_match_the_contact_list():
    """The tracked events come from sensors; at every control step they equal what the contact list says."""
    env = TabletopEnv()
    actions = _expert_actions(env, seed=11)
    env.reset(seed=11)
    m = env.model
    robot = np.array([m.body(m.geom_bodyid[g]).name.startswith("panda") for g in range(m.ngeom)])
    table = m.geom("table").id
    seen_both = 0
    for a in actions:
        env.apply_action(a)
        sd = env.data.sensordata
        adr = np.array([env._sens_obj[o.spec.name] for o in env.objects])
        both = (sd[adr[:, 0]] > 0) & (sd[adr[:, 1]] > 0)
        np.testing.assert_array_equal(both, env._finger_contacts()[0])
        g1, g2 = env._contacts()
        rt = bool(((robot[g1] & (g2 == table)) | (robot[g2] & (g1 == table))).any())
        assert (sd[env._sens_table] > 0) == rt
        pos = sd[adr[:, 2, None] + np.arange(3)]
        np.testing.assert_array_equal(pos, env.data.xpos[[env._obj_body[o.spec.name] for o in env.objects]])
        seen_both += both.any()
    assert seen_both > 20  # the grasp was observed
    env.close()


def test_physics_model_holds_only_the_episode_objects():
    """Each episode simulates a model with just its objects; the render model is posed like it."""
    env = TabletopEnv()
    for seed in (1, 2):
        env.reset(seed=seed)
        m = env.model
        bodies = {m.body(b).name for b in range(m.nbody) if m.body(b).name.startswith("obj_")}
        assert bodies == {"obj_" + o.spec.name.replace(" ", "_") for o in env.objects}
        rd = env._sync_render_data()
        mujoco.mj_forward(m, env.data)  # after mj_step xpos lags qpos by one step; the render poses from qpos
        for o in env.objects:
            b = "obj_" + o.spec.name.replace(" ", "_")
            np.testing.assert_allclose(rd.body(b).xpos, env.data.body(b).xpos, atol=1e-12)
        parked = [o for o in CATALOGUE if o.name not in {p.spec.name for p in env.objects}]
        assert all(rd.body("obj_" + o.name.replace(" ", "_")).xpos[0] > 2.0 for o in parked)  # out of view
    env.close()


def test_step_follows_gymnasium_conventions():
    """Issue 16: no silent clipping, no stepping before reset or after the episode ended, clear messages."""
    from reranker.errors import EnvStateError

    with pytest.raises(EnvStateError, match=r"step\(\) before reset\(\)"):
        TabletopEnv().step(np.zeros(8))
    made = gym.make("TabletopPanda-Push-v0", max_episode_steps=2)  # push: an unmoved target reads "timeout"
    e = made.unwrapped
    made.reset(seed=0)
    hold = np.append(e.joint_positions(), 0.0)
    beyond = hold.copy()
    beyond[0] = e.joint_upper[0] + 0.01
    with pytest.raises(InvalidInputError, match=r"joint 1 = 2\.907\d* \(valid \[-2\.8973, 2\.8973\]\).*not clipped"):
        e.step(beyond)
    with pytest.raises(InvalidInputError, match=r"gripper = 1\.2 \(valid \[0\.0000, 1\.0000\]\)"):
        e.step(np.r_[hold[:7], 1.2])
    with pytest.raises(InvalidInputError, match="action must be 8 numbers: 7 joint position targets.*got str 'open'"):
        e.step("open")
    with pytest.raises(InvalidInputError, match="of real numbers; got an array of complex"):
        e.step(hold + 1j)
    edge = hold.copy()
    edge[0] = e.joint_upper[0] + 1e-6  # float32 rounding of the bound: accepted
    made.step(edge)
    *_, truncated, info = made.step(hold)
    assert truncated and info["failure_reason"] == "timeout"  # truncated by TimeLimit, the target never moved
    with pytest.raises(EnvStateError, match=r"after the episode ended .* call reset\(\)"):
        made.step(hold)
    made.reset(seed=0)  # a new episode steps again
    assert made.step(hold)[3] is False
    e.reset(seed=1)
    clipped = gym.wrappers.ClipAction(e)  # clipping is the user's explicit choice
    clipped.step(beyond)
    assert e._q_cmd[0] == pytest.approx(e.joint_upper[0], abs=1e-6)
    e.close()


def test_object_poses_give_environment_state_in_the_trajectory_convention():
    from scipy.spatial.transform import Rotation

    from envs.tabletop.env import ENV_STATE_QUAT_ORDER, object_poses

    e = TabletopEnv()
    obs, _ = e.reset(seed=4)
    pos, quat, present = object_poses(obs["environment_state"])
    k = len(e.objects)
    assert ENV_STATE_QUAT_ORDER == "wxyz" and present.tolist() == [True] * k + [False] * (6 - k)
    for j, o in enumerate(e.objects):
        b = e._obj_body[o.spec.name]
        np.testing.assert_allclose(pos[j], e.data.xpos[b], atol=1e-6)
        np.testing.assert_allclose(quat[j], e.data.xquat[b][[1, 2, 3, 0]], atol=1e-6)  # scalar last
        yaw = Rotation.from_quat(quat[j]).as_euler("xyz")[2]  # scipy reads (x, y, z, w): the trajectories' order
        assert abs(np.angle(np.exp(1j * (yaw - o.init_yaw)))) < 0.05
    e.close()


def test_scenes_hold_the_minimum_and_same_category_pairs_when_asked():
    from envs.tabletop.catalogue import Category

    env = gym.make("TabletopPanda-v0").unwrapped
    rng = np.random.default_rng(0)
    counts = [len(env._sample_scene(rng)) for _ in range(1000)]
    assert min(counts) >= 3  # a draw that placed fewer is drawn again
    paired = gym.make("TabletopPanda-v0", same_category_share=1.0).unwrapped
    with_pair = 0
    for _ in range(200):
        cats = [o.spec.category for o in paired._sample_scene(rng) if o.spec.category is not Category.RECEPTACLE]
        with_pair += len(set(cats)) < len(cats)
    assert with_pair >= 190  # all but a pair member that found no room
    with pytest.raises(InvalidInputError, match="same_category_share"):
        gym.make("TabletopPanda-v0", same_category_share=1.5)


def test_reset_to_rebuilds_a_scene_and_swapped_trades_places():
    env = gym.make("TabletopPanda-v0").unwrapped
    obs, _ = env.reset(seed=7)
    objects, task = [dataclasses.replace(o) for o in env.objects], env.current_task
    obs2, info = env.reset_to(objects, task)
    # the same scene, the same image (up to edge pixels: the objects settle a second time, sub-millimetre)
    assert (obs2["pixels"] != obs["pixels"]).any(-1).mean() < 1e-3
    assert info["task"] == task.instruction
    moved = env.swapped(env.objects, 0, 1)
    assert np.allclose(moved[0].init_pos[:2], env.objects[1].init_pos[:2])
    assert np.allclose(moved[1].init_pos[:2], env.objects[0].init_pos[:2])
    assert moved[0].init_pos[2] == moved[0].spec.half_height
    assert env.scene_is_clear(env.objects)
    crowded = env.swapped(env.objects, 0, 1)
    crowded[0].init_pos = crowded[1].init_pos.copy()
    assert not env.scene_is_clear(crowded)
    with pytest.raises(InvalidInputError, match="indexes objects"):
        env.reset_to(objects[:1], dataclasses.replace(task, target=3))
