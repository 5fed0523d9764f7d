"""Tasks and the multitask env: every (robot, task) steps; rewards and metrics against hand-computed values."""

import math

import pytest
import torch

from hypergnc.envs import EnvCfg, MultiTaskEnv
from hypergnc.envs.augment import AugmentCfg
from hypergnc.sim.math import quat_from_euler_zyx
from hypergnc.tasks import TASKS, TRAINING_TASKS, ZERO_SHOT_TASKS
from hypergnc.tasks.obstacles import curriculum_count
from hypergnc.tasks.scripted import PoseController

ROBOTS = ("intball2", "floating_platform")


def make_env(robot, task, n=8, seed=0, **kw):
    return MultiTaskEnv(EnvCfg(robot=robot, tasks=(task,), envs_per_task=n, seed=seed, **kw))



@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("task", list(TASKS))
def test_every_task_steps(robot, task):
    env = make_env(robot, task, n=16)
    obs = env.get_observations()
    assert obs["policy"].shape == (16, env.spec.obs_dim)
    assert obs["embedding"].shape == (16, 5) and obs["task_id"].shape == (16, 1)
    used = set(TASKS[task].slots) | {"vel", "prev_actions"}
    gen = torch.Generator().manual_seed(0)
    for _ in range(40):
        obs, reward, done, extras = env.step(torch.rand(16, 8, generator=gen))
        assert torch.isfinite(obs["policy"]).all() and torch.isfinite(reward).all()
        assert reward.shape == (16,) and done.shape == (16,) and extras["time_outs"].shape == (16,)
        for slot in env.spec.obs_slots:
            if slot.name not in used:
                assert (obs["policy"][:, slot.offset : slot.offset + slot.size] == 0).all(), slot.name
    assert any(k.startswith(f"reward/{task}/") for k in extras["log"])
    emb = obs["embedding"]
    lo = torch.tensor(env.spec.task(task).embedding_low)
    hi = torch.tensor(env.spec.task(task).embedding_high)
    assert ((emb >= lo - 1e-6) & (emb <= hi + 1e-6)).all()


def test_embedding_ranges_equal_the_paper_table():
    spec = make_env("intball2", "docking").spec
    u = (0.8, 1.0)
    expected = {  # (pos, att, vel, brake, safe), paper Table "Semantic Embedding"
        "navigation_obstacles": [u, None, None, u, u],
        "docking": [u, u, None, u, None],
        "inspection": [(0.7, 1.0), u, u, None, None],
        "track_velocities": [None, None, u, None, None],
        "docking_obstacles": [u, u, None, u, u],
        "stabilization": [u, None, u, u, None],
        "point_navigation": [u, None, None, u, None],
    }
    for name, dims in expected.items():
        t = spec.task(name)
        lo = tuple(d[0] if d else 0.0 for d in dims)
        hi = tuple(d[1] if d else 0.0 for d in dims)
        assert t.embedding_low == lo and t.embedding_high == hi, name
    assert set(spec.trained_tasks) == {"docking"}
    assert {t.name for t in spec.tasks} == set(TRAINING_TASKS) | set(ZERO_SHOT_TASKS)


def test_curriculum_formula():
    assert curriculum_count(0.5, 1, 8) == pytest.approx(4.5)
    assert curriculum_count(0.0, 1, 8) == pytest.approx(7 / (1 + math.exp(3.5)) + 1)
    assert curriculum_count(1.0, 1, 8) == pytest.approx(7 / (1 + math.exp(-3.5)) + 1)
    env = make_env("intball2", "navigation_obstacles", n=4, curriculum_steps=100)
    assert env.tasks[0].field.num_active == round(curriculum_count(0.0, 1, 7))  # the authors' 7 at most
    for _ in range(100):
        env.step(torch.zeros(4, 8))
    assert env.tasks[0].field.num_active == round(curriculum_count(1.0, 1, 7))


def _set_pose(task, pos, att, vel, ang):
    ids = torch.arange(task.n)
    task.write_state(ids, pos_w=pos.expand(task.n, -1), att=att.expand(task.n, *att.shape[1:]),
                     lin_vel_w=vel.expand(task.n, -1), ang_vel_b=ang.expand(task.n, -1))


# The hand-computed docking case (Int-Ball2): 2 m from the goal along x, yaw 0.5 rad off, 1 m/s, 0.7 rad/s, the
# previous distance 2.1 m, and the unweighted terms it earns.
DOCKING_CASE_TERMS = {
    "pose": 2.0 * math.exp(-2.0) * math.exp(-0.5),
    "lin_vel": -0.08 * 0.5,
    "ang_vel": -0.08 * 0.2,
    "boundary": -10.0 * math.exp(-8.0),
    "progress": 1.5 * 0.1 * 8.0,
}


def _set_docking_case(task) -> torch.Tensor:
    """Put every env of a docking-like task in the hand-computed case; returns its attitude."""
    task.goal_pos_w[:] = torch.tensor([1.0, 2.0, 3.0])
    task.goal_att[:] = torch.tensor([1.0, 0.0, 0.0, 0.0])
    att = quat_from_euler_zyx(torch.tensor([0.5]), torch.tensor([0.0]), torch.tensor([0.0]))
    _set_pose(task, torch.tensor([[3.0, 2.0, 3.0]]), att, torch.tensor([[0.0, 1.0, 0.0]]),
              torch.tensor([[0.0, 0.0, 0.7]]))
    task.prev_dist[:] = 2.1
    return att


def test_docking_reward_by_hand():
    env = make_env("intball2", "docking", n=2)
    task = env.tasks[0]
    att = _set_docking_case(task)
    reward, terminated, terms = task.step()
    expected = DOCKING_CASE_TERMS
    for k, v in expected.items():
        assert terms[k][0].item() == pytest.approx(v, rel=1e-5, abs=1e-7), k
    assert reward[0].item() == pytest.approx(sum(expected.values()), rel=1e-5)
    assert not terminated.any()
    _set_pose(task, torch.tensor([[12.0, 2.0, 3.0]]), att, torch.zeros(1, 3), torch.zeros(1, 3))
    assert task.step()[1].all(), "beyond 10 m docking fails"


def test_track_velocities_reward_by_hand():
    env = make_env("floating_platform", "track_velocities", n=1)
    task = env.tasks[0]
    task.target_lin_b[:] = torch.tensor([0.5, 0.0])
    task.target_ang_b[:] = torch.tensor([0.2])
    _set_pose(task, torch.zeros(1, 2), torch.tensor([math.pi / 2]), torch.tensor([[0.0, 0.3]]),
              torch.tensor([[0.0]]))
    # Body frame at yaw 90 deg: world (0, 0.3) is body (0.3, 0): errors 0.2, 0, 0.2.
    reward, terminated, terms = task.step()
    assert terms["lin"].item() == pytest.approx(0.2 * math.exp(-0.2) + 0.2, rel=1e-5)
    assert terms["ang"].item() == pytest.approx(0.2 * math.exp(-0.2), rel=1e-5)
    assert not terminated.any()


def test_inspection_progress_is_the_authors_plain_delta():
    """Inspection pays 3.0·Δd (authors' code), not 3.0·Δd·(30 − d) (paper table): at d = 2 m after gaining 0.1 m
    the term is 0.3, where the table's form gives 8.4."""
    env = make_env("intball2", "inspection", n=1)
    task = env.tasks[0]
    goal0 = task.goals_pos_w[0, 0].clone()
    _set_pose(task, (goal0 + torch.tensor([2.0, 0.0, 0.0])).unsqueeze(0), task.goals_att[:, 0],
              torch.zeros(1, 3), torch.zeros(1, 3))
    task.prev_dist[:] = 2.1
    _, _, terms = task.step()
    assert terms["progress"].item() == pytest.approx(3.0 * 0.1, rel=1e-5)
    heading = task.heading_error().item()
    assert terms["pose"].item() == pytest.approx(0.3 * math.exp(-2.0 / 0.5) * math.exp(-heading / 0.5), rel=1e-5)
    task.cfg.progress_distance_factor = True  # the paper's table, kept as an option
    task.prev_dist[:] = 2.1
    _, _, terms = task.step()
    assert terms["progress"].item() == pytest.approx(3.0 * 0.1 * 28.0, rel=1e-5)


def test_inspection_reach_bonus_and_goal_advance():
    env = make_env("intball2", "inspection", n=1)
    task = env.tasks[0]
    goal0 = task.goals_pos_w[0, 0].clone()
    _set_pose(task, (goal0 + torch.tensor([0.05, 0.0, 0.0])).unsqueeze(0), task.goals_att[:, 0],
              torch.zeros(1, 3), torch.zeros(1, 3))
    task.prev_dist[:] = 0.05
    reward, terminated, terms = task.step()
    assert terms["goal_reached"].item() == 10.0
    assert task.goal_index.item() == 1 and not terminated.any()
    d_new = torch.linalg.vector_norm(task.goals_pos_w[0, 1] - task.pos_w[0]).item()
    assert task.prev_dist.item() == pytest.approx(d_new, rel=1e-6)
    obs = torch.zeros(1, env.obs_dim)
    task.goal_index[:] = task.num_goals - 1  # at the last goal: no next goals
    task.observe(obs)
    s = env.spec.slot("next_goals")
    assert (obs[:, s.offset : s.offset + s.size] == 0).all()


@pytest.mark.parametrize("robot", ["intball2", "floating_platform"])
def test_inspection_draws_six_to_nine_goals_as_the_authors_code(robot):
    """The authors' randi(6, 10) samples [6, 10): every count from 6 to 9 occurs, 10 never, over 512 episodes
    (with 6-10 drawn, about 100 of them would have ten goals)."""
    env = make_env(robot, "inspection", n=512)
    counts = torch.bincount(env.tasks[0].num_goals, minlength=11)
    assert counts[:6].sum() == 0 and counts[10] == 0
    assert (counts[6:10] > 80).all(), counts.tolist()


def test_evaluation_draws_the_protocols_goal_count_whatever_the_spec_says():
    """A bundle whose spec records the old 6-10 goals (every bundle exported before the fix) is still evaluated —
    ``hypergnc eval`` and ``twin run`` both build ``evaluation_cfg`` — over the protocol's 6-9; training from that
    spec keeps its 6-10."""
    import dataclasses

    from hypergnc.envs.config import build_spec, env_cfg_from_spec, evaluation_cfg

    old = TASKS["inspection"].cfg_cls(num_goals=(6, 10))
    spec = build_spec(EnvCfg(robot="intball2", tasks=tuple(TRAINING_TASKS), task_cfgs={"inspection": old}))
    assert spec.task("inspection").params["num_goals"] == [6, 10]
    train = env_cfg_from_spec(spec)
    env = MultiTaskEnv(evaluation_cfg(train, "inspection", 512, seed=0))
    assert int(env.tasks[0].num_goals.max()) == 9 and int(env.tasks[0].num_goals.min()) == 6
    env = MultiTaskEnv(dataclasses.replace(train, tasks=("inspection",), envs_per_task=512))
    assert int(env.tasks[0].num_goals.max()) == 10


def test_inspection_reach_needs_the_heading_too():
    """At the goal position with the attitude 0.3 rad off (tolerance π/20 = 0.157 rad): not reached; 0.1 rad:
    reached."""
    import math

    from hypergnc.sim.math import quat_mul

    for off, reached in ((0.3, False), (0.1, True)):
        env = make_env("intball2", "inspection", n=1)
        task = env.tasks[0]
        goal0 = task.goals_pos_w[0, 0].clone()
        turn = torch.tensor([[math.cos(off / 2), 0.0, 0.0, math.sin(off / 2)]], dtype=task.goals_att.dtype)
        _set_pose(task, goal0.unsqueeze(0), quat_mul(task.goals_att[:, 0], turn), torch.zeros(1, 3),
                  torch.zeros(1, 3))
        task.prev_dist[:] = 0.0
        _, _, terms = task.step()
        assert (terms["goal_reached"].item() == 10.0) is reached, off
        assert task.goal_index.item() == (1 if reached else 0)


def test_navigation_collision_penalty_and_nearest_first():
    env = make_env("intball2", "navigation_obstacles", n=1)
    task = env.tasks[0]
    f = task.field
    f.active[:] = False
    f.active[0, :3] = True
    f.radius[0, :3] = 0.15
    f.pos_w[0, 0] = task.pos_w[0] + torch.tensor([2.0, 0.0, 0.0])
    f.pos_w[0, 1] = task.pos_w[0] + torch.tensor([0.0, 0.2, 0.0])  # overlaps: 0.2 < 0.15 + 0.1
    f.pos_w[0, 2] = task.pos_w[0] + torch.tensor([0.0, 0.0, 1.0])
    task.att[:] = torch.tensor([1.0, 0.0, 0.0, 0.0])
    reward, _, terms = task.step()
    assert terms["collision"].item() == -50.0
    obs = torch.zeros(1, env.obs_dim)
    task.observe(obs)
    s = env.spec.slot("obstacles")
    o = obs[0, s.offset : s.offset + s.size].reshape(4, 4)
    gaps = torch.tensor([0.2 - 0.25, 1.0 - 0.25, 2.0 - 0.25])
    torch.testing.assert_close(o[:3, 0], (1 - gaps / 3.0).clamp(0, 1))
    torch.testing.assert_close(o[0, 1:], torch.tensor([0.0, 1.0, 0.0]))
    assert (o[3] == 0).all(), "inactive obstacles read as nothing near"
    c = env.spec.slot("collision")
    assert obs[0, c.offset].item() == 1.0


def test_metrics_on_a_crafted_trajectory():
    """Thrust on, so the velocity error changes every step: the trajectory mean (velocity tracking) and the final
    value (docking) differ, and the expected numbers come from the states themselves, recorded inside each step
    (before the episode-end reset), not from the metric code."""
    env = MultiTaskEnv(EnvCfg(robot="intball2", tasks=("track_velocities", "docking"), envs_per_task=4,
                              episode_length_s=2.0))
    tv, dock = env.tasks
    seen = {"e_v": [], "e_v_norm": [], "e_p": []}
    real_tv_step, real_dock_step = tv.step, dock.step

    def tv_step():
        err = tv.target_lin_b - tv.lin_vel_b
        seen["e_v"].append(err.abs().mean(-1).clone())
        seen["e_v_norm"].append(torch.linalg.vector_norm(err, dim=-1).clone())
        return real_tv_step()

    def dock_step():
        seen["e_p"].append(torch.linalg.vector_norm(dock.goal_pos_w - dock.pos_w, dim=-1).clone())
        return real_dock_step()

    tv.step, dock.step = tv_step, dock_step
    thrust = torch.zeros(8, 8)
    thrust[:, :2] = 1.0  # two propellers: the robot accelerates (and turns), so the error moves each step
    steps = 0
    while not (env.episodes_completed == 1).all():
        env.step(thrust)
        steps += 1
    assert steps == env.max_episode_length and env.extras["time_outs"].all()
    e_v = torch.stack(seen["e_v"]).mean(0)
    assert ((torch.stack(seen["e_v"])[-1] - e_v).abs() > 0.01).all(), "the trajectory should not be constant"
    m = env.first_episode_metrics
    torch.testing.assert_close(m["track_velocities"]["e_v"], e_v, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(m["track_velocities"]["e_v_norm"], torch.stack(seen["e_v_norm"]).mean(0), rtol=1e-5,
                               atol=1e-6)
    final = seen["e_p"][-1]
    assert ((torch.stack(seen["e_p"]).mean(0) - final).abs() > 0.005).all(), "the final error is not the mean"
    torch.testing.assert_close(m["docking"]["e_p"], final, rtol=1e-5, atol=1e-6)
    # The same finished-episode values reach extras["log"] for the logger.
    torch.testing.assert_close(env.extras["log"]["episode/docking/e_p"], final, rtol=1e-5, atol=1e-6)
    assert env.extras["log"]["episode/docking/return"].shape == (4,)


def test_seed_determinism():
    out = []
    for seed in (5, 5, 6):
        env = MultiTaskEnv(EnvCfg(robot="floating_platform", envs_per_task=4, seed=seed))
        gen = torch.Generator().manual_seed(0)
        for _ in range(30):
            obs, *_ = env.step(torch.rand(16, 8, generator=gen))
        out.append(obs["policy"].clone())
    assert torch.equal(out[0], out[1]) and not torch.equal(out[0], out[2])


def test_embedding_sampling_modes_and_override():
    env = make_env("intball2", "docking", n=4, embedding_sampling="episode")
    e0 = env.embedding.clone()
    env.step(torch.zeros(4, 8))
    assert torch.equal(env.embedding, e0)
    env = make_env("intball2", "docking", n=4, embedding_sampling="step")
    e0 = env.embedding.clone()
    env.step(torch.zeros(4, 8))
    assert not torch.equal(env.embedding, e0)
    env.set_embedding((1.0, 1.0, 0.0, 1.0, 1.0))
    env.step(torch.zeros(4, 8))
    assert (env.embedding == torch.tensor([1.0, 1.0, 0.0, 1.0, 1.0])).all()
    with pytest.raises(ValueError, match="embedding must be 5 values"):
        env.set_embedding((1.0, 2.0, 0.0, 0.0, 0.0))


def test_bad_env_config_is_named():
    with pytest.raises(ValueError, match="unknown task 'dock'"):
        MultiTaskEnv(EnvCfg(tasks=("dock",)))
    with pytest.raises(ValueError, match="embedding_sampling"):
        MultiTaskEnv(EnvCfg(embedding_sampling="sometimes", envs_per_task=1))


@pytest.mark.parametrize("robot", ROBOTS)
def test_scripted_controller_docks_and_beats_zero_thrust(robot):
    returns = {}
    for policy in ("pd", "zero"):
        env = make_env(robot, "docking", n=32, seed=3)
        task = env.tasks[0]
        ctl = PoseController(env.robot, env.num_envs)
        for _ in range(env.max_episode_length):
            if policy == "pd":
                actions = ctl(task.pos_w, task.att, task.lin_vel_w, task.ang_vel_b, task.goal_pos_w, task.goal_att)
            else:
                actions = torch.zeros(env.num_envs, 8)
            env.step(actions)
        assert (env.episodes_completed == 1).all()
        returns[policy] = env.first_episode_return.mean().item()
        if policy == "pd":
            m = env.first_episode_metrics["docking"]
            assert m["e_p"].max().item() < 0.01, m["e_p"]
            assert m["e_o"].max().item() < math.radians(5.0), m["e_o"]
    assert returns["pd"] > returns["zero"] + 100.0, returns


def test_robot_level_reward_terms_by_hand():
    env = make_env("intball2", "track_velocities", n=1)
    cmd = torch.zeros(1, 8)
    cmd[0, 0] = 1.0  # one propeller at full thrust (0.8 N)
    _, _, _, extras = env.step(cmd)
    log = extras["log"]
    tau = 0.078 * 0.8  # [N·m] its reaction torque
    assert log["reward/robot/action_rate"].item() == pytest.approx(-0.015 * 1.0)
    assert log["reward/robot/thruster_torque"].item() == pytest.approx(-0.25 * tau, rel=1e-5)
    assert log["reward/robot/net_reaction_torque"].item() == pytest.approx(-0.05 * tau, rel=1e-5)
    env2 = make_env("floating_platform", "track_velocities", n=1)
    assert not any(k.startswith("reward/robot/") for k in env2.step(cmd)[3]["log"])


def test_priority_rewards_weight_each_term_by_its_dimension():
    env = make_env("intball2", "docking", n=2, augment=AugmentCfg(priority_rewards=True))
    task = env.tasks[0]
    _set_docking_case(task)
    # Docking's table mean is 0.9 on pos, att and brake: pos 0.45 -> 0.5, att 0.3 -> 1/3, brake 1.8 -> 2; env 1
    # sits at the mean (the unweighted reward). vel and safe are not docking's: they weight nothing.
    env.embedding[:] = torch.tensor([[0.45, 0.3, 0.7, 1.8, 0.6], [0.9, 0.9, 0.0, 0.9, 0.0]])
    env.augment.before_rewards()
    _, _, terms = task.step()
    expected = [
        {"pose": 2.0 * math.exp(-2.0) * math.exp(-0.5 / 3.0), "lin_vel": -0.08 * 0.5 * 2.0,
         "ang_vel": -0.08 * 0.2 * 2.0, "boundary": -10.0 * math.exp(-8.0), "progress": 1.5 * 0.1 * 8.0 * 0.5},
        DOCKING_CASE_TERMS,
    ]
    for i, exp in enumerate(expected):
        for k, v in exp.items():
            assert terms[k][i].item() == pytest.approx(v, rel=1e-5, abs=1e-7), (i, k)

    nav = make_env("floating_platform", "navigation_obstacles", n=1, augment=AugmentCfg(priority_rewards=True))
    t = nav.tasks[0]
    f = t.field
    f.active[:] = False
    f.active[0, 0] = True
    f.radius[0, 0] = 0.15
    f.pos_w[0, 0] = t.pos_w[0]  # a collision
    nav.embedding[:] = torch.tensor([[0.9, 0.0, 0.0, 0.9, 0.45]])  # safe at half its mean
    nav.augment.before_rewards()
    assert t.step()[2]["collision"].item() == pytest.approx(-25.0)

    tv = make_env("floating_platform", "track_velocities", n=1, augment=AugmentCfg(priority_rewards=True))
    t = tv.tasks[0]
    t.target_lin_b[:] = 0.0
    t.target_ang_b[:] = 0.0
    _set_pose(t, torch.zeros(1, 2), torch.tensor([0.0]), torch.zeros(1, 2), torch.zeros(1, 1))
    tv.embedding[:] = torch.tensor([[0.0, 0.0, 0.6, 0.0, 0.0]])  # vel 0.6 / 0.9
    tv.augment.before_rewards()
    assert t.step()[0].item() == pytest.approx(3 * 0.2 * 0.6 / 0.9, rel=1e-5)


def test_priority_rewards_use_the_embedding_the_action_saw():
    env = make_env("floating_platform", "docking", n=64, augment=AugmentCfg(priority_rewards=True))
    before = env.embedding.clone()
    env.step(torch.zeros(64, env.num_actions))
    assert not torch.equal(env.embedding, before), "embeddings are resampled every step"
    ref = env.augment.priority_ref
    torch.testing.assert_close(env.augment.priority, torch.where(ref > 0, before / ref, torch.ones_like(ref)))
    off = make_env("floating_platform", "docking", n=4)
    assert off.tasks[0].priority is None and off.tasks[0].w("att") == 1.0


def test_embedding_active_low_widens_training_draws_only():
    env = make_env("floating_platform", "docking", n=4096, augment=AugmentCfg(embedding_active_low=0.3))
    e = env.embedding
    for d in (0, 1, 3):  # pos, att, brake
        assert e[:, d].min() < 0.35 and e[:, d].min() >= 0.3 and e[:, d].max() <= 1.0
    assert (e[:, 2] == 0).all() and (e[:, 4] == 0).all(), "inactive dimensions stay 0"
    assert env.spec.task("docking").embedding_low == (0.8, 0.8, 0.0, 0.8, 0.0), "the spec keeps the paper's table"
    with pytest.raises(ValueError, match="embedding_active_low"):
        make_env("floating_platform", "docking", n=4, augment=AugmentCfg(embedding_active_low=1.5))


def test_embedding_train_ranges_set_one_dimension_of_one_task():
    env = MultiTaskEnv(EnvCfg(robot="floating_platform", tasks=("docking", "navigation_obstacles"),
                              envs_per_task=2048, augment=AugmentCfg(
                                  embedding_active_low=0.3,
                                  embedding_train_ranges=("docking:safe:0:1", "navigation_obstacles:pos:0.9:0.95"))))
    dock, nav = env.embedding[:2048], env.embedding[2048:]
    assert dock[:, 4].min() < 0.05 and dock[:, 4].max() > 0.95, "docking's safe drawn over [0, 1]"
    assert dock[:, 0].min() < 0.35, "the other dimensions keep embedding_active_low"
    assert nav[:, 0].min() >= 0.9 and nav[:, 0].max() <= 0.95, "the entry overrides embedding_active_low"
    assert nav[:, 4].min() < 0.35 and (env.augment.priority_ref[:2048, 4] == 0).all(), \
        "the reward reference stays the table's"
    assert env.spec.task("docking").embedding_high[4] == 0.0, "the spec keeps the paper's table"
    for bad, msg in (("dock:safe:0:1", "not trained here"), ("docking:speed:0:1", "unknown dimension"),
                     ("docking:safe:0", "task:dim:low:high"), ("docking:safe:0.6:0.2", "low <= high"),
                     ("docking:safe:a:1", "numbers")):
        with pytest.raises(ValueError, match=msg):
            make_env("floating_platform", "docking", n=4, augment=AugmentCfg(embedding_train_ranges=(bad,)))


@pytest.mark.parametrize("robot", ROBOTS)
def test_observation_decoy_shows_a_random_attitude_goal_the_reward_ignores(robot):
    from hypergnc.envs.config import evaluation_cfg

    kw = dict(robot=robot, tasks=("navigation_obstacles",), envs_per_task=64, seed=5)
    plain = MultiTaskEnv(EnvCfg(**kw))
    decoy = MultiTaskEnv(EnvCfg(**kw, augment=AugmentCfg(observation_decoys=("navigation_obstacles:goal_att",))))
    ga = decoy.spec.slot("goal_att")
    obs_p, obs_d = plain.reset()["policy"], decoy.reset()["policy"]
    seen = obs_d[:, ga.offset: ga.offset + ga.size]
    assert (obs_p[:, ga.offset: ga.offset + ga.size] == 0).all(), "without a decoy the slot is empty"
    task = decoy.tasks[0]
    torch.testing.assert_close(seen, decoy.geo.att_obs(task.att, decoy.augment.decoy_goal_att))
    if robot == "intball2":  # rotation-matrix columns of a real attitude error: unit columns
        torch.testing.assert_close(seen[:, :3].norm(dim=-1), torch.ones(64))
    assert seen.std(0).min() > 0.1, "a different goal per env"
    others = [s for s in decoy.spec.obs_slots if s.name != "goal_att"]
    for s in others:  # everything else identical to the plain env (same seed)
        torch.testing.assert_close(obs_d[:, s.offset: s.offset + s.size], obs_p[:, s.offset: s.offset + s.size])
    actions = torch.rand(64, decoy.num_actions, generator=torch.Generator().manual_seed(1))
    before = decoy.augment.decoy_goal_att.clone()
    _, r_p, _, _ = plain.step(actions)
    _, r_d, _, _ = decoy.step(actions)
    torch.testing.assert_close(r_d, r_p)  # the reward does not see it
    done = torch.zeros(64, dtype=torch.bool)
    done[:5] = True
    decoy._reset_envs(done)
    redrawn = decoy.augment.decoy_goal_att
    assert not torch.equal(redrawn[:5], before[:5]) and torch.equal(redrawn[5:], before[5:])
    # a checkpoint saved without decoys loads and the decoys get goals; evaluation never shows decoys
    decoy.load_state_dict(plain.state_dict())
    goals = decoy.augment.decoy_goal_att
    assert goals.abs().sum(-1).min() > 0 if robot == "intball2" else goals.any()
    assert evaluation_cfg(decoy.cfg, "navigation_obstacles", 4, 0).augment.observation_decoys == ()
    # in a share of the episodes only: the others keep the slot empty (point navigation's and stabilization's input)
    half = MultiTaskEnv(EnvCfg(**{**kw, "envs_per_task": 512},
                               augment=AugmentCfg(observation_decoys=("navigation_obstacles:goal_att:0.5",))))
    shown = half.reset()["policy"][:, ga.offset: ga.offset + ga.size].abs().sum(-1) > 0
    assert 0.4 < shown.float().mean() < 0.6 and torch.equal(shown, half.augment.decoy_on)
    for bad, msg in (("dock:goal_att", "not trained here"), ("navigation_obstacles:goal_pos", "no decoy"),
                     ("navigation_obstacles", "task:slot"), ("docking:goal_att", "observes goal_att itself"),
                     ("navigation_obstacles:goal_att:0", "in \\(0, 1\\]"),
                     ("navigation_obstacles:goal_att:x", "must be a number")):
        with pytest.raises(ValueError, match=msg):
            make_env(robot, "docking" if bad.startswith("docking") else "navigation_obstacles", n=4,
                     augment=AugmentCfg(observation_decoys=(bad,)))
    with pytest.raises(ValueError, match="given twice"):
        make_env(robot, "navigation_obstacles", n=4,
                 augment=AugmentCfg(observation_decoys=("navigation_obstacles:goal_att",
                                                        "navigation_obstacles:goal_att:0.5")))


@pytest.mark.parametrize("robot", ROBOTS)
def test_obstacle_free_episodes_show_the_empty_obstacle_slot_in_a_share_of_episodes(robot):
    from hypergnc.envs.config import evaluation_cfg

    kw = dict(robot=robot, tasks=("navigation_obstacles",), envs_per_task=512, seed=4)
    env = MultiTaskEnv(EnvCfg(**kw, augment=AugmentCfg(obstacle_free_episodes=("navigation_obstacles:0.25",))))
    plain = MultiTaskEnv(EnvCfg(**kw))
    sl = env.spec.slot("obstacles")
    field = env.tasks[0].field
    free = ~field.active.any(-1)
    assert 0.19 < free.float().mean() < 0.31, "about a quarter of the episodes have no obstacle"
    assert plain.tasks[0].field.active.any(-1).all(), "without the option every episode has obstacles"
    obs = env.get_observations()["policy"][:, sl.offset: sl.offset + sl.size]
    # (an episode with few obstacles may have none within the observed range yet: most show theirs)
    assert (obs[free] == 0).all() and (obs[~free].abs().sum(-1) > 0).float().mean() > 0.8
    # the other draws (goals, starts, obstacles of the other episodes) are those of the same seed without the option
    torch.testing.assert_close(env.tasks[0].goal_pos_w, plain.tasks[0].goal_pos_w)
    torch.testing.assert_close(field.pos_w[~free], plain.tasks[0].field.pos_w[~free])
    # nothing to hit: an obstacle-free episode never collides, wherever the robot flies
    env.sim.pos_w[:] = plain.tasks[0].field.pos_w[:, 0]  # onto the first obstacle of the plain env
    assert not field.update(env.sim.pos_w)[free].any() and field.update(env.sim.pos_w)[~free].all()
    # redrawn per episode on reset; evaluation never removes obstacles
    done = torch.zeros(512, dtype=torch.bool)
    done[:256] = True
    before = free.clone()
    env._reset_envs(done)
    after = ~field.active.any(-1)
    assert torch.equal(after[256:], before[256:]) and not torch.equal(after[:256], before[:256])
    assert evaluation_cfg(env.cfg, "navigation_obstacles", 4, 0).augment.obstacle_free_episodes == ()
    for bad, msg in (("docking:0.5", "has no obstacles"), ("navigation_obstacles", "task:p"),
                     ("navigation_obstacles:0", "in \\(0, 1\\]"), ("navigation_obstacles:x", "must be a number"),
                     ("dock:0.5", "not trained here")):
        with pytest.raises(ValueError, match=msg):
            make_env(robot, "docking" if bad.startswith("docking") else "navigation_obstacles", n=4,
                     augment=AugmentCfg(obstacle_free_episodes=(bad,)))
    with pytest.raises(ValueError, match="given twice"):
        make_env(robot, "navigation_obstacles", n=4,
                 augment=AugmentCfg(obstacle_free_episodes=("navigation_obstacles:0.5", "navigation_obstacles:0.25")))


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("task_name", ["navigation_obstacles", "docking_obstacles"])
def test_obstacles_never_cover_the_start_or_the_goal(robot, task_name):
    env = make_env(robot, task_name, n=1024, seed=3)
    task = env.tasks[0]
    task.set_curriculum(1.0)  # every count up to the authors' most
    ids = torch.arange(task.n)
    task.reset(ids)
    f = task.field
    counts = f.active.sum(-1)
    assert int(counts.max()) == f.cfg.max_obstacles and int(counts.min()) == f.cfg.count_low
    start = task.pos_w.clone()
    _, gap_start = f.clearance(start)
    _, gap_goal = f.clearance(task.goal_pos_w)
    assert gap_start.min().item() > 0.0, "an obstacle overlaps the robot's start"
    assert gap_goal.min().item() > 0.0, "an obstacle overlaps the goal"
    assert not f.update(start).any(), "no collision at the start"


def test_stabilization_reward_and_metrics_by_hand():
    env = make_env("floating_platform", "stabilization", n=1)
    task = env.tasks[0]
    task.goal_pos_w[:] = torch.tensor([1.0, 1.0])
    # body frame at yaw 90 deg: world velocity (0, 0.3) is body (0.3, 0)
    _set_pose(task, torch.tensor([[1.0, 1.5]]), torch.tensor([math.pi / 2]), torch.tensor([[0.0, 0.3]]),
              torch.tensor([[-0.4]]))
    reward, terminated, terms = task.step()
    assert terms["lin"].item() == pytest.approx(0.2 * math.exp(-0.3) + 0.2, rel=1e-5)
    assert terms["ang"].item() == pytest.approx(0.2 * math.exp(-0.4), rel=1e-5)
    assert terms["position"].item() == pytest.approx(math.exp(-0.5), rel=1e-5)
    assert reward.item() == pytest.approx(sum(t.item() for t in terms.values()), rel=1e-6)
    assert not terminated.any(), "stabilization never fails"
    m = task.metric_values()
    assert m["e_v"].item() == pytest.approx(0.3, rel=1e-5) and m["e_w"].item() == pytest.approx(0.4, rel=1e-5)
    obs = torch.zeros(1, env.obs_dim)
    task.observe(obs)
    s = env.spec.slot("vel_error")
    torch.testing.assert_close(obs[0, s.offset:s.offset + s.size], torch.tensor([-0.3, 0.0, 0.4]),
                               rtol=1e-5, atol=1e-6)


def test_point_navigation_reward_has_no_collision_term_and_fails_beyond_10_m():
    env = make_env("intball2", "point_navigation", n=1)
    task = env.tasks[0]
    assert task.field.cfg.max_obstacles == 0 and not task.field.active.any()
    task.goal_pos_w[:] = torch.tensor([0.0, 0.0, 0.0])
    att = torch.tensor([[1.0, 0.0, 0.0, 0.0]])
    _set_pose(task, torch.tensor([[2.0, 0.0, 0.0]]), att, torch.tensor([[0.0, 1.0, 0.0]]),
              torch.tensor([[0.0, 0.0, 0.9]]))
    reward, terminated, terms = task.step()
    expected = {"position": math.exp(-2.0 / 0.8), "lin_vel": -0.05 * 0.5, "ang_vel": -0.05 * 0.4,
                "boundary": -10.0 * math.exp(-8.0)}
    assert set(terms) == set(expected), "no collision term"
    for k, v in expected.items():
        assert terms[k].item() == pytest.approx(v, rel=1e-5, abs=1e-7), k
    assert reward.item() == pytest.approx(sum(expected.values()), rel=1e-5)
    assert not terminated.any()
    _set_pose(task, torch.tensor([[10.5, 0.0, 0.0]]), att, torch.zeros(1, 3), torch.zeros(1, 3))
    assert task.step()[1].all()
    assert task.metric_values()["e_p"].item() == pytest.approx(10.5, rel=1e-6)


def test_docking_with_obstacles_is_docking_plus_the_collision_penalty():
    env = make_env("intball2", "docking_obstacles", n=1)
    task = env.tasks[0]
    f = task.field
    f.active[:] = False
    att = _set_docking_case(task)
    docking = DOCKING_CASE_TERMS
    reward, terminated, terms = task.step()
    assert terms["collision"].item() == 0.0
    for k, v in docking.items():
        assert terms[k].item() == pytest.approx(v, rel=1e-5, abs=1e-7), k
    assert reward.item() == pytest.approx(sum(docking.values()), rel=1e-5)
    f.active[0, 0] = True
    f.radius[0, 0] = 0.15
    f.pos_w[0, 0] = task.pos_w[0] + torch.tensor([0.0, 0.2, 0.0])  # overlaps
    task.prev_dist[:] = 2.0
    reward, terminated, terms = task.step()
    assert terms["collision"].item() == -50.0
    assert reward.item() == pytest.approx(sum(docking.values()) - 1.5 * 0.1 * 8.0 - 50.0, rel=1e-5)
    assert task.metric_values()["collided"].item() == 1.0 and not terminated.any(), "a collision does not end it"
    _set_pose(task, torch.tensor([[12.0, 2.0, 3.0]]), att, torch.zeros(1, 3), torch.zeros(1, 3))
    assert task.step()[1].all(), "beyond 10 m it fails"
