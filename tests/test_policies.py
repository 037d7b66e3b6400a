import numpy as np
import pytest

from dcwm_pipeline.envs import make_env
from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.policies import make_policy, policy_label
from dcwm_pipeline.rollout import rollout


@pytest.mark.slow
@pytest.mark.parametrize(
    "task", ["reach-v3", "push-v3", "button-press-v3", "drawer-open-v3", "door-open-v3", "pick-place-v3"]
)
def test_scripted_experts_succeed_in_at_least_90_percent_of_10_episodes(task):
    env = make_env(f"mw/{task}")
    policy = make_policy("scripted", env.spec)
    successes = sum(rollout(env, policy, seed).success_any for seed in range(10))
    assert successes >= 9, f"{task}: {successes}/10"


def test_noisy_policy_is_reproducible_per_seed_and_differs_from_expert():
    env = make_env("mw/reach-v3")
    noisy = make_policy("scripted", env.spec, noise=0.3, epsilon=0.2, seed=0)
    a, b = rollout(env, noisy, 4), rollout(env, noisy, 4)
    np.testing.assert_array_equal(a.actions, b.actions)
    expert = rollout(env, make_policy("scripted", env.spec), 4)
    assert not np.allclose(a.actions, expert.actions)
    assert np.abs(a.actions).max() <= 1.0
    assert a.info["noise"] == 0.3 and a.info["epsilon"] == 0.2 and a.info["seed"] == 4


def test_random_policy_stays_in_bounds_and_works_on_dmc():
    env = make_env("dmc/cartpole-swingup", max_env_steps=20)
    episode = rollout(env, make_policy("random", env.spec, seed=1), seed=1)
    assert episode.length == 10 and np.abs(episode.actions).max() <= 1.0 and episode.truncations[-1]


def test_policy_errors():
    spec = make_env("dmc/cartpole-swingup").spec
    with pytest.raises(DcwmError, match="only for MetaWorld"):
        make_policy("scripted", spec)
    with pytest.raises(DcwmError, match="unknown policy"):
        make_policy("expert", spec)
    with pytest.raises(DcwmError, match="epsilon"):
        make_policy("random", spec, epsilon=2.0)
    assert policy_label("scripted", 0.1, 0.05) == "scripted-n0.1-e0.05"
