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


ENSEMBLE_KWARGS = {
    "information_measure": "pairwise_kl",
    "variance_floor": "residual",
    "prior_scale": 1.0,
    "prior_function": "fourier",
    "prior_lengthscale": 1.0,
}


def test_nested_overrides_update_the_models_own_kwargs():
    env_id = "sb3_bae/Unichain-v0"
    assert bae_settings(env_id, "ensemble")["dynamics_kwargs"] == ENSEMBLE_KWARGS
    merged = bae_settings(env_id, "ensemble", dynamics_kwargs={"prior_scale": 0.5})["dynamics_kwargs"]
    assert merged == {**ENSEMBLE_KWARGS, "prior_scale": 0.5}
    jensen_renyi = bae_settings(env_id, "ensemble", dynamics_kwargs={"information_measure": "jensen_renyi"})
    assert jensen_renyi["dynamics_kwargs"] == {**ENSEMBLE_KWARGS, "information_measure": "jensen_renyi"}
    assert DYNAMICS_SETTINGS["ensemble"]["dynamics_kwargs"] == ENSEMBLE_KWARGS  # not modified
    assert bae_settings(env_id, "svgp", dynamics_kwargs={"n_inducing": 8})["dynamics_kwargs"] == {"n_inducing": 8}
    assert bae_settings(env_id, "ensemble", dynamics_kwargs=None)["dynamics_kwargs"] is None  # the model's own defaults
    # The tables' nested dicts are never handed out: changing a result cannot change the next run's settings
    settings = bae_settings(env_id, "ensemble")
    settings["dynamics_kwargs"]["information_measure"] = "jensen_renyi"
    assert bae_settings(env_id, "ensemble")["dynamics_kwargs"] == ENSEMBLE_KWARGS


def test_the_experiments_ensemble_settings():
    # BAE DeepEns's final settings (docs/results/chain_screens/README.md, sessions 27 and 34): the pairwise-KL
    # estimate, GP-draw priors, the residual variance floor and the planner's entropy floor
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_bae.experiments.methods_bae import make_bae

    env_id = "sb3_bae/Unichain-v0"
    model = make_bae(make_vec_env(env_id, n_envs=1, seed=0), env_id, "ensemble", seed=0)
    assert model.dynamics.information_measure == "pairwise_kl"
    assert (model.dynamics.variance_floor, model.dynamics.prior_scale) == ("residual", 1.0)
    assert (model.dynamics.prior_function, model.dynamics.prior_lengthscale) == ("fourier", 1.0)
    assert model.planning_min_entropy == 0.3
    divergence = {"information_measure": "jensen_renyi"}
    jensen_renyi = make_bae(make_vec_env(env_id, n_envs=1, seed=0), env_id, "ensemble", seed=0, dynamics_kwargs=divergence)
    # An override changes that one entry: the paper's measure, with this package's priors and floors
    assert jensen_renyi.dynamics.information_measure == "jensen_renyi" and jensen_renyi.dynamics.prior_function == "fourier"
