import numpy as np
import pytest

from dcwm_pipeline.envs import list_tasks, make_env, parse_env_id
from dcwm_pipeline.errors import DcwmError

MW_TASKS = list_tasks("mw")


def test_metaworld_has_all_50_v3_tasks():
    assert len(MW_TASKS) == 50 and all(t.endswith("-v3") for t in MW_TASKS)


@pytest.mark.parametrize("task", MW_TASKS)
def test_every_metaworld_task_resets_and_steps(task):
    env = make_env(f"mw/{task}")
    obs = env.reset(seed=0)
    assert obs.shape == (39,) and obs.dtype == np.float32
    for _ in range(3):
        step = env.step(np.zeros(4, dtype=np.float32))
        assert step.observation.shape == (39,) and np.isfinite(step.reward)
    env.close()


def test_metaworld_protocol_defaults_fixed_length_and_truncation():
    env = make_env("mw/reach-v3")
    assert (
        env.spec.episode_length == 100 and env.spec.action_repeat == 2 and env.spec.control_freq == pytest.approx(40.0)
    )
    env.reset(0)
    steps = [env.step(np.zeros(4)) for _ in range(100)]
    assert [s.truncated for s in steps] == [False] * 99 + [True]
    assert not any(s.terminated for s in steps)
    with pytest.raises(DcwmError, match="reset"):
        env.step(np.zeros(4))


def test_metaworld_reset_seed_fixes_goal_and_each_seed_differs():
    env = make_env("mw/push-v3")
    a, b, a_again = env.reset(1), env.reset(2), env.reset(1)
    np.testing.assert_array_equal(a, a_again)
    assert not np.allclose(a[-3:], b[-3:]), "goal must be re-randomised between seeds"
    assert np.abs(a[-3:]).sum() > 0, "goal must be observable"


def test_action_repeat_sums_rewards_over_substeps():
    one = make_env("mw/reach-v3", action_repeat=1, max_env_steps=10)
    two = make_env("mw/reach-v3", action_repeat=2, max_env_steps=10)
    one.reset(3)
    two.reset(3)
    action = np.array([0.5, -0.2, 0.1, 0.0], dtype=np.float32)
    r1 = one.step(action).reward + one.step(action).reward
    s2 = two.step(action)
    assert s2.reward == pytest.approx(r1, rel=1e-6)
    assert two.spec.episode_length == 5


def test_terminate_on_success_is_configurable():
    from dcwm_pipeline.policies import make_policy
    from dcwm_pipeline.rollout import rollout

    env = make_env("mw/reach-v3", terminate_on_success=True)
    episode = rollout(env, make_policy("scripted", env.spec), seed=0)
    assert episode.terminations[-1] and episode.success[-1] and episode.length < 100


def test_bad_actions_and_unknown_tasks_are_user_errors():
    env = make_env("mw/reach-v3")
    env.reset(0)
    with pytest.raises(DcwmError, match="shape"):
        env.step(np.zeros(3))
    with pytest.raises(DcwmError, match="non-finite"):
        env.step(np.array([np.nan, 0, 0, 0]))
    with pytest.raises(DcwmError, match="did you mean mw/reach-v3"):
        parse_env_id("mw/reech-v3")
    with pytest.raises(DcwmError, match="unknown environment"):
        parse_env_id("gym/CartPole")
    assert parse_env_id("mw/reach") == ("mw", "reach-v3")


def test_corner_cameras_are_turned_upright():
    import mujoco

    env = make_env("mw/reach-v3")
    env.reset(0)
    ours = env.render("corner2", 48)
    raw_renderer = mujoco.Renderer(env.raw.model, 48, 48)
    raw_renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
    raw_renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
    raw_renderer.update_scene(env.raw.data, camera="corner2")
    raw = raw_renderer.render()
    raw_renderer.close()
    np.testing.assert_array_equal(ours, raw[::-1, ::-1])
    assert ours.std() > 5  # not blank
    np.testing.assert_array_equal(env.render("topview", 48).shape, (48, 48, 3))
    with pytest.raises(DcwmError, match="unknown camera"):
        env.render("nope", 48)


def test_dmcontrol_task_resets_steps_and_renders():
    env = make_env("dmc/cartpole-swingup")
    assert env.spec.suite == "dmc" and not env.spec.has_success and env.spec.episode_length == 500
    a, a_again = env.reset(5), env.reset(5)
    np.testing.assert_array_equal(a, a_again)
    step = env.step(np.ones(env.spec.act_dim))
    assert step.observation.shape == (env.spec.obs_dim,) and not step.success
    image = env.render(size=32)
    assert image.shape == (32, 32, 3) and image.std() > 1
