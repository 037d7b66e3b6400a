import numpy as np
import pytest

from dcwm_pipeline.data.episode import Episode
from dcwm_pipeline.data.replay import ReplayBuffer
from dcwm_pipeline.errors import DcwmError


def episode(T: int, index: int, terminated: bool = False) -> Episode:
    """Observations encode (episode index, step) so every sample can be traced back."""
    obs = np.stack([np.full(T + 1, index), np.arange(T + 1)], 1).astype(np.float32)
    term, trunc = np.zeros(T, bool), np.zeros(T, bool)
    (term if terminated else trunc)[-1] = True
    return Episode(
        obs, np.zeros((T, 1), np.float32), np.arange(T, dtype=np.float32) + 1, term, trunc, np.zeros(T, bool)
    )


def test_slices_never_cross_episode_boundaries():
    buf = ReplayBuffer(2, 1, horizon=5, n_step=3, gamma=0.9)
    lengths = [7, 5, 12, 3, 9]  # the 3-step episode is too short for a horizon-5 slice
    for i, T in enumerate(lengths):
        buf.add(episode(T, i))
    assert len(buf) == sum(lengths) and buf.num_slices == sum(T - 5 + 1 for T in lengths if T >= 5)
    batch = buf.sample(4000, np.random.default_rng(0))
    ep, step = batch.obs[..., 0], batch.obs[..., 1]
    assert (ep == ep[:, :1]).all(), "a slice mixes episodes"
    assert (np.diff(step, axis=1) == 1).all()
    assert 3 not in set(ep[:, 0].tolist())
    for i, T in enumerate(lengths):
        if T >= 5:
            starts = set(step[ep[:, 0] == i, 0].astype(int).tolist())
            assert starts == set(range(T - 5 + 1)), f"episode {i} start coverage"


def test_nstep_returns_stop_at_termination_and_bootstrap_after_truncation():
    gamma = 0.9
    buf = ReplayBuffer(2, 1, horizon=1, n_step=3, gamma=gamma)
    buf.add(episode(4, 0, terminated=True))  # rewards 1,2,3,4; terminal after step 3
    buf.add(episode(4, 1, terminated=False))  # same rewards; time limit after step 3
    buf._consolidate()
    # episode 0
    np.testing.assert_allclose(
        buf.arrays.ret[:4], [1 + 2 * gamma + 3 * gamma**2, 2 + 3 * gamma + 4 * gamma**2, 3 + 4 * gamma, 4], rtol=1e-6
    )
    np.testing.assert_allclose(buf.arrays.disc[:4], [gamma**3, 0.0, 0.0, 0.0], rtol=1e-6)
    np.testing.assert_array_equal(buf.arrays.obs[buf.arrays.next_row[:4]][:, 1], [3, 4, 4, 4])
    # episode 1: truncation bootstraps from the final observation with the right power of gamma
    np.testing.assert_allclose(buf.arrays.ret[4:], buf.arrays.ret[:4], rtol=1e-6)
    np.testing.assert_allclose(buf.arrays.disc[4:], [gamma**3, gamma**3, gamma**2, gamma], rtol=1e-6)
    np.testing.assert_array_equal(buf.arrays.obs[buf.arrays.next_row[4:]][:, 1], [3, 4, 4, 4])
    np.testing.assert_array_equal(buf.arrays.obs[buf.arrays.next_row[4:]][:, 0], [1, 1, 1, 1])


def test_observation_statistics_and_state_round_trip():
    buf = ReplayBuffer(2, 1, horizon=2, n_step=2, gamma=0.99)
    for i in range(3):
        buf.add(episode(6, i, terminated=i == 1))
    mean, std = buf.obs_stats()
    np.testing.assert_allclose(mean, [1.0, 3.0])
    clone = ReplayBuffer(2, 1, horizon=2, n_step=2, gamma=0.99)
    clone.load_state_arrays(buf.state_arrays())
    clone._consolidate()
    for name in ("obs", "act", "rew", "ret", "disc", "next_row", "starts"):
        np.testing.assert_array_equal(getattr(clone.arrays, name), getattr(buf.arrays, name))


def test_bad_episodes_and_empty_replay_are_user_errors():
    buf = ReplayBuffer(2, 1, horizon=5, n_step=3, gamma=0.99)
    with pytest.raises(DcwmError, match="no episode"):
        buf.add(episode(3, 0))
        buf.sample(1, np.random.default_rng(0))
    bad = episode(6, 0)
    bad.rewards[2] = np.nan
    with pytest.raises(DcwmError, match="non-finite"):
        buf.add(bad)


def test_mixed_batches_draw_online_data_in_proportion_until_the_ratio_caps_it():
    """One online episode must not make up half of every batch (that collapsed a pretrained policy)."""
    from dcwm_pipeline.training.online import mixed_batch

    def buffer(episodes: int, value: float) -> ReplayBuffer:
        buf = ReplayBuffer(3, 2, 2, 1, 0.9)
        for _ in range(episodes):
            T = 11
            buf.add(
                Episode(
                    np.full((T + 1, 3), value, np.float32),
                    np.zeros((T, 2), np.float32),
                    np.zeros(T, np.float32),
                    np.zeros(T, bool),
                    np.arange(T) == T - 1,
                    np.zeros(T, bool),
                )
            )
        return buf

    rng = np.random.default_rng(0)
    offline = buffer(9, 0.0)
    for online_episodes, online_share in ((0, 0.0), (1, 0.1), (9, 0.5), (30, 0.5)):
        batch = mixed_batch(offline, buffer(online_episodes, 1.0), 1000, 0.5, rng)
        assert len(batch.obs) == 1000 and abs(batch.obs[:, 0, 0].mean() - online_share) < 1e-9, online_episodes
    assert mixed_batch(None, buffer(2, 1.0), 10, 0.5, rng).obs.min() == 1.0  # from scratch: online only
