"""Transition storage, action encoding, normalisation and input checks (``sb3_bae.dynamics.data``)."""

import pickle

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_bae.dynamics.data import ActionEncoder, Normalizer, TransitionDataset, check_finite, check_spaces

OBS_SPACE = spaces.Box(-5.0, 5.0, (3,))
BOX_ACTIONS = spaces.Box(np.array([-1.0, 0.0], dtype=np.float32), np.array([1.0, 2.0], dtype=np.float32))


def _random_transitions(n: int, action_space: spaces.Space, seed: int = 0):
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, 3))
    next_obs = obs + rng.normal(scale=0.1, size=(n, 3))
    if isinstance(action_space, spaces.Discrete):
        actions = rng.integers(action_space.n, size=n)
    else:
        actions = rng.uniform(-3.0, 3.0, size=(n, 2))  # partly out of bounds, to exercise the clipping
    return obs, actions, next_obs


def test_discrete_actions_are_one_hot():
    encoder = ActionEncoder(spaces.Discrete(4))
    assert encoder.dim == 4
    expected = np.eye(4)[[2, 0, 3]]
    np.testing.assert_array_equal(encoder(th.tensor([2, 0, 3])).numpy(), expected)
    np.testing.assert_array_equal(encoder(th.tensor([[2], [0], [3]])).numpy(), expected)
    assert encoder(th.tensor([1]), th.float64).dtype == th.float64


def test_unchecked_one_hot_equals_checked_one_hot():
    encoder = ActionEncoder(spaces.Discrete(3, start=-1))
    actions = th.tensor([1, -1, 0, 1])
    for dtype in (th.float32, th.float64):
        unchecked = encoder(actions, dtype, checked=False)
        assert unchecked.dtype == dtype
        th.testing.assert_close(unchecked, encoder(actions, dtype), rtol=0, atol=0)
    with pytest.raises(RuntimeError):  # the checked path rejects an action outside the space
        encoder(th.tensor([-2]))


def test_box_actions_are_clipped_to_bounds():
    encoder = ActionEncoder(BOX_ACTIONS)
    assert encoder.dim == 2
    actions = th.tensor([[-3.0, 0.5], [0.5, 5.0], [0.2, -1.0]])
    expected = np.clip(actions.numpy(), BOX_ACTIONS.low, BOX_ACTIONS.high)
    np.testing.assert_allclose(encoder(actions).numpy(), expected)


def test_dataset_stores_raw_transitions_and_grows():
    dataset = TransitionDataset(OBS_SPACE, BOX_ACTIONS, capacity=4)
    obs, actions, next_obs = _random_transitions(11, BOX_ACTIONS)
    for start in range(0, 11, 3):  # several adds past the initial capacity
        dataset.add(obs[start : start + 3], actions[start : start + 3], next_obs[start : start + 3])
    assert len(dataset) == 11
    np.testing.assert_allclose(dataset.observations.numpy(), obs, rtol=1e-6)
    np.testing.assert_allclose(dataset.actions.numpy(), actions, rtol=1e-6)  # raw: the model clips when encoding
    np.testing.assert_allclose(dataset.next_observations.numpy(), next_obs, rtol=1e-6)
    assert dataset.observations.dtype == th.float32
    both = np.concatenate([obs, next_obs])
    np.testing.assert_allclose(dataset.obs_low.numpy(), both.min(0), rtol=1e-6)
    np.testing.assert_allclose(dataset.obs_high.numpy(), both.max(0), rtol=1e-6)
    np.testing.assert_allclose(dataset.max_step.numpy(), np.abs(next_obs - obs).max(0), rtol=1e-6)
    np.testing.assert_allclose(dataset.visited_states().numpy(), np.unique(both, axis=0), rtol=1e-6)


def test_dataset_pickled_without_newer_summaries_recomputes_them():
    # BAEPPO.save pickles the dataset whole: one saved before max_step existed must load and keep growing.
    dataset = TransitionDataset(OBS_SPACE, BOX_ACTIONS)
    dataset.add(*_random_transitions(7, BOX_ACTIONS))
    state = dict(dataset.__dict__)
    del state["max_step"]
    old = TransitionDataset.__new__(TransitionDataset)
    old.__setstate__(state)
    th.testing.assert_close(old.max_step, dataset.max_step)
    old.add(*_random_transitions(2, BOX_ACTIONS, seed=1))
    assert len(old) == 9
    restored = pickle.loads(pickle.dumps(dataset))
    for name in ("obs_low", "obs_high", "max_step"):
        th.testing.assert_close(getattr(restored, name), getattr(dataset, name))


def test_discrete_actions_are_one_column():
    dataset = TransitionDataset(OBS_SPACE, spaces.Discrete(3))
    obs, actions, next_obs = _random_transitions(5, spaces.Discrete(3))
    dataset.add(obs, actions, next_obs)
    assert dataset.actions.shape == (5, 1)
    np.testing.assert_array_equal(dataset.actions[:, 0].numpy(), actions)


def test_model_statistics_match_numpy():
    from sb3_bae.dynamics import make_dynamics

    model = make_dynamics("ensemble", OBS_SPACE, spaces.Discrete(3), n_members=2)
    dataset = model.make_dataset()
    obs, actions, next_obs = _random_transitions(200, spaces.Discrete(3))
    dataset.add(obs[:50], actions[:50], next_obs[:50])
    dataset.add(obs[50:], actions[50:], next_obs[50:])
    model.fit(dataset, 0)
    np.testing.assert_allclose(model.input_normalizer.mean[:3].numpy(), obs.mean(axis=0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(model.input_normalizer.std[:3].numpy(), obs.std(axis=0), rtol=1e-5)
    np.testing.assert_allclose(model.target_normalizer.mean.numpy(), (next_obs - obs).mean(axis=0), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(model.target_normalizer.std.numpy(), (next_obs - obs).std(axis=0), rtol=1e-4)
    # One-hot columns are left unnormalised, the observation columns are not.
    np.testing.assert_array_equal(model.input_normalizer.mean[3:].numpy(), [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(model.input_normalizer.std[3:].numpy(), [1.0, 1.0, 1.0])
    inputs, targets = model.normalized_data(dataset)
    expected = (np.concatenate([obs, np.zeros((200, 3))], axis=1) - model.input_normalizer.mean.numpy()) / (
        model.input_normalizer.std.numpy()
    )
    expected[:, 3:] = np.eye(3)[actions]
    np.testing.assert_allclose(inputs.numpy(), expected, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(targets.std(0, unbiased=False).numpy(), [1.0, 1.0, 1.0], rtol=1e-4)


def test_dataset_state_dict_round_trip():
    dataset = TransitionDataset(OBS_SPACE, BOX_ACTIONS, capacity=2)
    dataset.add(*_random_transitions(9, BOX_ACTIONS))
    restored = TransitionDataset(OBS_SPACE, BOX_ACTIONS)
    restored.load_state_dict(dataset.state_dict())
    assert len(restored) == 9
    for name in ("observations", "actions", "next_observations", "rewards", "obs_low", "obs_high", "max_step"):
        th.testing.assert_close(getattr(restored, name), getattr(dataset, name))
    # Still usable after loading: adding continues where it left off.
    restored.add(*_random_transitions(2, BOX_ACTIONS, seed=1))
    assert len(restored) == 11
    th.testing.assert_close(restored.observations[:9], dataset.observations)


def test_normalizer_fit_mask_floor_and_inverse():
    obs, _, _ = _random_transitions(1000, spaces.Discrete(2))
    obs[:, 1] = 0.7  # a constant feature: centred, not scaled (dividing by a tiny std blows new values up)
    data = th.as_tensor(np.concatenate([obs, np.eye(2)[np.arange(1000) % 2]], axis=1), dtype=th.float32)
    normalizer = Normalizer(5, min_std=1e-3)
    normalizer.fit(data, th.tensor([True, True, True, False, False]))
    np.testing.assert_allclose(normalizer.std[1].item(), 1.0)
    np.testing.assert_allclose(normalizer.mean[1].item(), 0.7, rtol=1e-6)
    np.testing.assert_allclose(normalizer.mean[:3].numpy(), obs.mean(axis=0), rtol=1e-4, atol=1e-4)
    np.testing.assert_array_equal(normalizer.mean[3:].numpy(), [0.0, 0.0])  # masked one-hot columns untouched
    np.testing.assert_array_equal(normalizer.std[3:].numpy(), [1.0, 1.0])
    normalized = normalizer(data)
    assert bool(th.isfinite(normalized).all())
    np.testing.assert_allclose(normalized[:, [0, 2]].std(dim=0, unbiased=False).numpy(), [1.0, 1.0], rtol=1e-3)
    th.testing.assert_close(normalizer.inverse(normalized), data, rtol=1e-5, atol=1e-5)
    assert set(normalizer.state_dict()) == {"mean", "std"}  # buffers travel with the model


@pytest.mark.parametrize(
    "observation_space, action_space",
    [
        (spaces.Dict({"x": spaces.Box(-1, 1, (2,))}), spaces.Discrete(2)),
        (spaces.Box(-1, 1, (2, 2)), spaces.Discrete(2)),
        (spaces.Discrete(3), spaces.Discrete(2)),
        (spaces.Box(-1, 1, (2,)), spaces.MultiDiscrete([2, 2])),
        (spaces.Box(-1, 1, (2,)), spaces.Box(-1, 1, (2, 2))),
    ],
)
def test_unsupported_spaces_raise(observation_space, action_space):
    with pytest.raises(ValueError):
        check_spaces(observation_space, action_space)
    with pytest.raises(ValueError):
        TransitionDataset(observation_space, action_space)


def test_supported_spaces_pass():
    check_spaces(OBS_SPACE, spaces.Discrete(3))
    check_spaces(OBS_SPACE, BOX_ACTIONS)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_values_raise(bad):
    with pytest.raises(ValueError, match="observations"):
        check_finite("observations", th.tensor([0.0, bad]))
    check_finite("observations", th.tensor([0.0, 1.0]))
    dataset = TransitionDataset(OBS_SPACE, BOX_ACTIONS)
    obs, actions, next_obs = _random_transitions(3, BOX_ACTIONS)
    next_obs[1, 2] = bad
    with pytest.raises(ValueError):
        dataset.add(obs, actions, next_obs)
    assert len(dataset) == 0  # nothing half-written
