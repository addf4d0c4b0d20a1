"""bae_settings: our defaults, then the dynamics model's, then the paper's per-env values, then overrides."""

from sb3_bae.experiments.settings import DEFAULT_SETTINGS, DYNAMICS_SETTINGS, PAPER_SETTINGS, bae_settings


def test_settings_are_layered_in_order() -> None:
    env_id = "sb3_bae/Unichain-v0"
    assert bae_settings(env_id) == {**DEFAULT_SETTINGS, **PAPER_SETTINGS[env_id]}
    assert DEFAULT_SETTINGS["model_train_steps"] == 50
    assert bae_settings(env_id, "svgp")["model_train_steps"] == DYNAMICS_SETTINGS["svgp"]["model_train_steps"] == 10
    assert bae_settings(env_id, "ensemble")["model_train_steps"] == 50
    deep_kernel = bae_settings(env_id, "deep_kernel")
    assert deep_kernel["model_train_steps"] == DYNAMICS_SETTINGS["deep_kernel"]["model_train_steps"] == 20
    assert "imagined_obs_margin" not in deep_kernel and "imagined_obs_margin" not in bae_settings(env_id, "svgp")
    assert deep_kernel["horizon"] == 200 and deep_kernel["learning_rate"] == DEFAULT_SETTINGS["learning_rate"]
    assert bae_settings(env_id, "deep_kernel", model_train_steps=7, horizon=3)["model_train_steps"] == 7
    assert bae_settings(env_id, "deep_kernel", horizon=3)["horizon"] == 3
    assert bae_settings("not/registered-v0", "deep_kernel") == {**DEFAULT_SETTINGS, **DYNAMICS_SETTINGS["deep_kernel"]}


def test_the_experiments_spread_the_gps_starts_from_visited_states():
    # BAE GP's final setting (docs/results/chain_screens/README.md): half of the starts from visited states, spread
    # over the visited region; the ensemble draws its half uniformly, the deep kernel starts from the current state.
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_bae.experiments.methods_bae import make_bae

    expected = {"svgp": (0.5, "spread"), "ensemble": (0.5, "uniform"), "deep_kernel": (0.0, "uniform")}
    env_id = "sb3_bae/Unichain-v0"
    for dynamics, (fraction, sampling) in expected.items():
        model = make_bae(make_vec_env(env_id, n_envs=1, seed=0), env_id, dynamics, seed=0)
        assert (model.imagined_start_fraction, model.imagined_start_sampling) == (fraction, sampling), dynamics


def test_nested_overrides_update_the_models_own_kwargs():
    env_id = "sb3_bae/Unichain-v0"
    assert bae_settings(env_id, "ensemble")["dynamics_kwargs"] == {"information_measure": "pairwise_kl"}
    merged = bae_settings(env_id, "ensemble", dynamics_kwargs={"prior_scale": 1.0})["dynamics_kwargs"]
    assert merged == {"information_measure": "pairwise_kl", "prior_scale": 1.0}
    paper = bae_settings(env_id, "ensemble", dynamics_kwargs={"information_measure": "jensen_renyi"})
    assert paper["dynamics_kwargs"] == {"information_measure": "jensen_renyi"}
    assert DYNAMICS_SETTINGS["ensemble"]["dynamics_kwargs"] == {"information_measure": "pairwise_kl"}  # not modified
    assert bae_settings(env_id, "svgp", dynamics_kwargs={"n_inducing": 8})["dynamics_kwargs"] == {"n_inducing": 8}
    assert bae_settings(env_id, "ensemble", dynamics_kwargs=None)["dynamics_kwargs"] is None  # the model's own defaults
    # The tables' nested dicts are never handed out: changing a result cannot change the next run's settings
    settings = bae_settings(env_id, "ensemble")
    settings["dynamics_kwargs"]["information_measure"] = "jensen_renyi"
    assert bae_settings(env_id, "ensemble")["dynamics_kwargs"] == {"information_measure": "pairwise_kl"}


def test_the_experiments_ensemble_uses_the_pairwise_kl_estimate():
    # BAE DeepEns's final measure (docs/results/chain_screens/README.md, session 27)
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_bae.experiments.methods_bae import make_bae

    env_id = "sb3_bae/Unichain-v0"
    model = make_bae(make_vec_env(env_id, n_envs=1, seed=0), env_id, "ensemble", seed=0)
    assert model.dynamics.information_measure == "pairwise_kl"
    paper_measure = {"information_measure": "jensen_renyi"}
    paper = make_bae(make_vec_env(env_id, n_envs=1, seed=0), env_id, "ensemble", seed=0, dynamics_kwargs=paper_measure)
    assert paper.dynamics.information_measure == "jensen_renyi"
