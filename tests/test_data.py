"""Transition storage, action encoding, normalisation and input checks (``sb3_bae.dynamics.data``)."""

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


def test_box_actions_are_clipped_to_bounds():
    encoder = ActionEncoder(BOX_ACTIONS)
    assert encoder.dim == 2
    actions = th.tensor([[-3.0, 0.5], [0.5, 5.0], [0.2, -1.0]])
    expected = np.clip(actions.numpy(), BOX_ACTIONS.low, BOX_ACTIONS.high)
    np.testing.assert_allclose(encoder(actions).numpy(), expected)


def test_dataset_stores_inputs_and_state_differences_and_grows():
    dataset = TransitionDataset(OBS_SPACE, BOX_ACTIONS, capacity=4)
    obs, actions, next_obs = _random_transitions(11, BOX_ACTIONS)
    for start in range(0, 11, 3):  # several adds past the initial capacity
        dataset.add(obs[start : start + 3], actions[start : start + 3], next_obs[start : start + 3])
    assert len(dataset) == 11
    expected_inputs = np.concatenate([obs, np.clip(actions, BOX_ACTIONS.low, BOX_ACTIONS.high)], axis=1)
    np.testing.assert_allclose(dataset.inputs.numpy(), expected_inputs, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(dataset.targets.numpy(), next_obs - obs, rtol=1e-5, atol=1e-6)
    assert dataset.inputs.dtype == th.float32


def test_dataset_running_statistics_match_numpy():
    dataset = TransitionDataset(OBS_SPACE, spaces.Discrete(3))
    obs, actions, next_obs = _random_transitions(200, spaces.Discrete(3))
    dataset.add(obs[:50], actions[:50], next_obs[:50])
    dataset.add(obs[50:], actions[50:], next_obs[50:])
    inputs = np.concatenate([obs, np.eye(3)[actions]], axis=1)
    # SB3's RunningMeanStd starts from a prior of weight 1e-4, hence the tolerance.
    np.testing.assert_allclose(dataset.input_rms.mean, inputs.mean(axis=0), atol=1e-4)
    np.testing.assert_allclose(dataset.input_rms.var, inputs.var(axis=0), atol=1e-4)
    np.testing.assert_allclose(dataset.target_rms.mean, (next_obs - obs).mean(axis=0), atol=1e-4)
    np.testing.assert_allclose(dataset.target_rms.var, (next_obs - obs).var(axis=0), atol=1e-4)
    # One-hot columns are excluded from normalisation, the observation columns are not.
    np.testing.assert_array_equal(dataset.normalize_mask, [True, True, True, False, False, False])


def test_dataset_state_dict_round_trip():
    dataset = TransitionDataset(OBS_SPACE, BOX_ACTIONS, capacity=2)
    dataset.add(*_random_transitions(9, BOX_ACTIONS))
    restored = TransitionDataset(OBS_SPACE, BOX_ACTIONS)
    restored.load_state_dict(dataset.state_dict())
    assert len(restored) == 9
    th.testing.assert_close(restored.inputs, dataset.inputs)
    th.testing.assert_close(restored.targets, dataset.targets)
    np.testing.assert_array_equal(restored.input_rms.var, dataset.input_rms.var)
    assert restored.target_rms.count == dataset.target_rms.count
    # Still usable after loading: adding continues where it left off.
    restored.add(*_random_transitions(2, BOX_ACTIONS, seed=1))
    assert len(restored) == 11
    th.testing.assert_close(restored.inputs[:9], dataset.inputs)


def test_normalizer_update_mask_floor_and_inverse():
    dataset = TransitionDataset(OBS_SPACE, spaces.Discrete(2))
    # A constant feature: its std must be floored, not zero (1000 rows, so that the 1e-4-weight prior of
    # RunningMeanStd does not lift its variance above the floor).
    obs, actions, next_obs = _random_transitions(1000, spaces.Discrete(2))
    obs[:, 1] = 0.7
    dataset.add(obs, actions, next_obs)
    normalizer = Normalizer(dataset.input_dim, min_std=1e-3)
    normalizer.update(dataset.input_rms, dataset.normalize_mask)
    np.testing.assert_allclose(normalizer.std[1].item(), 1e-3, rtol=1e-6)
    np.testing.assert_allclose(normalizer.mean[:3].numpy(), obs.mean(axis=0), rtol=1e-4, atol=1e-4)
    np.testing.assert_array_equal(normalizer.mean[3:].numpy(), [0.0, 0.0])  # masked one-hot columns untouched
    np.testing.assert_array_equal(normalizer.std[3:].numpy(), [1.0, 1.0])
    normalized = normalizer(dataset.inputs)
    assert bool(th.isfinite(normalized).all())
    np.testing.assert_allclose(normalized[:, [0, 2]].std(dim=0, unbiased=False).numpy(), [1.0, 1.0], rtol=1e-3)
    th.testing.assert_close(normalizer.inverse(normalized), dataset.inputs, rtol=1e-5, atol=1e-5)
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
