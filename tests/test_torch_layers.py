import warnings

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.vec_env import VecNormalize

import sb3_bae  # noqa: F401
from sb3_bae import BAEPPO
from sb3_bae.common.torch_layers import BoxScalingExtractor


def test_bounded_dimensions_map_to_the_unit_box():
    space = spaces.Box(np.array([-1.2, -0.07, -np.inf]), np.array([0.6, 0.07, np.inf]), dtype=np.float32)
    extractor = BoxScalingExtractor(space)
    obs = th.tensor([[-1.2, -0.07, 5.0], [0.6, 0.07, -3.0], [-0.3, 0.0, 0.0]])
    expected = th.tensor([[-1.0, -1.0, 5.0], [1.0, 1.0, -3.0], [0.0, 0.0, 0.0]])
    assert extractor.features_dim == 3
    assert th.allclose(extractor(obs), expected, atol=1e-6)


def test_huge_finite_bounds_warn():
    big = float(np.finfo(np.float32).max)
    space = spaces.Box(np.array([-1.0, -big, -1e6]), np.array([1.0, big, 1e6]), dtype=np.float32)
    with pytest.warns(UserWarning, match=r"dimensions \[1, 2\] have finite bounds"):
        BoxScalingExtractor(space)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        BoxScalingExtractor(space, scale=False)  # nothing is scaled: nothing to warn about
        BoxScalingExtractor(spaces.Box(-100.0, 100.0, (3,)))


def test_unbounded_or_unscaled_is_the_flatten_extractor():
    unbounded = spaces.Box(-np.inf, np.inf, (2, 2), dtype=np.float32)
    obs = th.randn(4, 2, 2)
    for extractor in (BoxScalingExtractor(unbounded), BoxScalingExtractor(spaces.Box(-2, 2, (2, 2)), scale=False)):
        assert not extractor.scales
        assert th.equal(extractor(obs), FlattenExtractor(unbounded)(obs))


@pytest.mark.parametrize("normalize", [False, True])
def test_baeppo_policy_scales_unless_vec_normalize_did(normalize):
    env = make_vec_env("sb3_bae/MountainCarSparse-v0", n_envs=1, seed=0)
    if normalize:
        env = VecNormalize(env, norm_reward=False)
    model = BAEPPO("MlpPolicy", env, learning_starts=2, n_steps=4, horizon=2, n_imagined=2, model_train_steps=1, seed=0)
    extractor = model.policy.features_extractor
    assert isinstance(extractor, BoxScalingExtractor) and extractor.scales is (not normalize)
    # SB3's plain extractor stays one argument away
    plain = BAEPPO("MlpPolicy", env, policy_kwargs={"features_extractor_class": FlattenExtractor}, seed=0)
    assert type(plain.policy.features_extractor) is FlattenExtractor


def test_other_policy_classes_keep_their_extractor_under_vec_normalize():
    from stable_baselines3.common.policies import ActorCriticPolicy

    env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=0), norm_reward=False)
    model = BAEPPO(ActorCriticPolicy, env, seed=0)
    assert type(model.policy.features_extractor) is FlattenExtractor
