import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

from sb3_bae.experiments.unichain_profile import ChainProfileCallback, main, profile_run

TINY = {"horizon": 5, "n_imagined": 2, "model_train_steps": 2, "planning_epochs": 1, "dynamics_kwargs": {"n_inducing": 4}}


def test_profiles_after_the_warm_up_with_the_chain_seen_by_the_model() -> None:
    profiles = profile_run("sb3_bae/Unichain-v0", "svgp", seed=0, steps=16, every=4, learning_starts=6, **TINY)
    assert [p.step for p in profiles] == [8, 12, 16]
    for profile in profiles:
        assert profile.information_gain.shape == profile.predicted_move.shape == (3, 50)
        assert np.all(profile.information_gain >= 0) and np.all(np.isfinite(profile.predicted_move))
        assert profile.prob_right.shape == (50,) and np.all((profile.prob_right > 0) & (profile.prob_right < 1))
        assert profile.visited == sorted(profile.visited) and profile.state in profile.visited
        assert np.all(np.diff(profile.imagined_states) >= 0) and np.all(profile.aleatoric_var > 0)
    # More data where the agent went: the information gain there is below the unvisited far end's
    last = profiles[-1]
    assert last.information_gain[:, last.visited].mean() < last.information_gain[:, -5:].mean()
    assert "EIG(right)" in last.format(stride=10)


def test_cli_prints_and_bad_models_are_refused(capsys) -> None:
    main(["--dynamics", "svgp", "--steps", "12", "--every", "6", "--method-kwargs", '{"horizon": 3, "learning_starts": 5}'])
    assert capsys.readouterr().out.count("imagined state quantiles") == 2  # steps 6 and 12
    with pytest.raises(TypeError, match="BAEPPO"):
        PPO("MlpPolicy", make_vec_env("sb3_bae/Unichain-v0", n_envs=1), n_steps=8).learn(8, callback=ChainProfileCallback())
    with pytest.raises(ValueError, match="every"):
        ChainProfileCallback(every=0)
