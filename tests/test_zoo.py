import argparse
import configparser
import importlib
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import optuna
import pytest
import yaml
from rl_zoo3 import hyperparams_opt
from rl_zoo3.exp_manager import ExperimentManager
from rl_zoo3.utils import ALGOS
from stable_baselines3 import PPO

import sb3_bae.zoo
from sb3_bae import BAEPPO
from sb3_bae.common.random_agent import RandomAgent
from sb3_bae.envs import ENV_IDS
from sb3_bae.experiments.methods import METHODS
from sb3_bae.experiments.settings import DEFAULT_SETTINGS, DYNAMICS_SETTINGS, ENTROPY_COEF, PAPER_SETTINGS, PPO_SETTINGS
from sb3_bae.metrics import CoverageCallback
from sb3_bae.train import with_default_conf_file
from sb3_bae.wrappers import IntrinsicRewardLogger, PredictionErrorBonus, VIMEBonus
from sb3_bae.zoo import ZOO_ALGOS, ZOO_METHODS, build_configs, config_path

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "sb3_bae" / "zoo" / "hyperparams"
BAE_FILES = {"bae_ppo": "svgp", "bae_ppo_dk": "deep_kernel", "bae_ppo_ensemble": "ensemble"}
TINY_BAE = ["horizon:4", "n_imagined:2", "model_train_steps:2", "planning_epochs:1", "learning_starts:4"]


def _load(algo):
    return yaml.safe_load((CONFIGS / f"{algo}.yml").read_text())


@pytest.mark.parametrize("algo", sorted(ZOO_METHODS))
def test_files_are_the_generated_configs(algo):
    # One source of truth: the YAML on disk is what sb3_bae.zoo.configs generates (python -m sb3_bae.zoo)
    assert config_path(algo) == CONFIGS / f"{algo}.yml"
    assert _load(algo) == build_configs(algo)
    assert METHODS[ZOO_METHODS[algo].name] is ZOO_METHODS[algo]


@pytest.mark.parametrize("algo", sorted(BAE_FILES))
def test_bae_yaml_matches_paper_settings(algo):
    config = _load(algo)
    assert set(config) == set(ENV_IDS) == set(PAPER_SETTINGS)
    for env_id, paper in PAPER_SETTINGS.items():
        entry = config[env_id]
        for key in ("learning_starts", "n_imagined", "horizon"):
            assert entry[key] == paper[key], (env_id, key)
        for key, value in {**DEFAULT_SETTINGS, **DYNAMICS_SETTINGS.get(BAE_FILES[algo], {})}.items():
            assert entry[key] == value
        assert entry["dynamics"] == BAE_FILES[algo]
        assert entry["n_timesteps"] == gym.spec(env_id).max_episode_steps  # T: one episode
        assert "sb3_bae.metrics.CoverageCallback" in entry["callback"]


def test_paper_values_spelled_out():
    # The paper's numbers (section 5, appendix D), independent of PAPER_SETTINGS
    config = _load("bae_ppo")
    expected = {
        "sb3_bae/Unichain-v0": (200, 10),
        "sb3_bae/MountainCarSparse-v0": (400, 50),
        "sb3_bae/PointUMaze-v0": (4000, 500),
        "sb3_bae/PointUMaze-v1": (4000, 500),
        "sb3_bae/PointMediumMaze-v0": (5000, 500),
    }
    for env_id, (horizon_t, warm_up) in expected.items():
        assert config[env_id]["n_timesteps"] == horizon_t and config[env_id]["learning_starts"] == warm_up
        assert config[env_id]["n_imagined"] == 10
    assert config["sb3_bae/PointUMaze-v0"]["horizon"] == config["sb3_bae/PointMediumMaze-v0"]["horizon"] == 20
    assert config["sb3_bae/MountainCarSparse-v0"]["horizon"] == 100


def test_reactive_configs():
    ppo, l2, vime = _load("ppo"), _load("ppo_l2"), _load("ppo_vime")
    for env_id in ENV_IDS:
        assert ppo[env_id]["ent_coef"] == ENTROPY_COEF > 0
        for config in (l2, vime):
            assert {k: config[env_id][k] for k in PPO_SETTINGS} == PPO_SETTINGS
            assert config[env_id]["ent_coef"] == 0.0
    assert next(iter(l2[ENV_IDS[0]]["vec_env_wrapper"][0])) == "sb3_bae.wrappers.PredictionErrorBonus"
    assert next(iter(vime[ENV_IDS[0]]["vec_env_wrapper"][0])) == "sb3_bae.wrappers.VIMEBonus"


def test_registration():
    for algo, cls in ZOO_ALGOS.items():
        assert ALGOS[algo] is cls
        assert algo in hyperparams_opt.HYPERPARAMS_SAMPLER and algo in hyperparams_opt.HYPERPARAMS_CONVERTER
    assert ALGOS["bae_ppo"] is BAEPPO and ALGOS["random"] is RandomAgent and ALGOS["ppo_vime"] is PPO
    # Every config file has an algorithm of its name
    assert {path.stem for path in CONFIGS.glob("*.yml")} <= set(ALGOS)
    importlib.reload(sb3_bae.zoo)  # idempotent
    assert ALGOS["bae_ppo"] is BAEPPO


def test_bae_sampler():
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    keys = {"horizon", "n_imagined", "eig_coef", "planning_epochs", "learning_rate", "model_train_steps"}
    for _ in range(5):
        trial = study.ask()
        params = hyperparams_opt.HYPERPARAMS_SAMPLER["bae_ppo"](trial, 0, 1, {})
        assert set(params) == keys
        assert 0.1 <= params["eig_coef"] <= 10 and 1e-4 <= params["learning_rate"] <= 3e-3
        assert params["horizon"] in (5, 10, 20, 50, 100, 200)
        assert hyperparams_opt.HYPERPARAMS_CONVERTER["bae_ppo"](trial.params) == params
    model = BAEPPO("MlpPolicy", "sb3_bae/Unichain-v0", **params)
    assert model.horizon == params["horizon"] and model.eig_coef == pytest.approx(params["eig_coef"])
    assert hyperparams_opt.HYPERPARAMS_SAMPLER["bae_ppo_dk"] is hyperparams_opt.HYPERPARAMS_SAMPLER["bae_ppo"]


def _zoo_args(**overrides):
    values = dict(env_kwargs=None, algo="", n_timesteps=-1)
    values.update(overrides)
    return argparse.Namespace(**values)


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("algo", sorted(ZOO_METHODS))
def test_every_config_loads_for_every_env(algo, env_id, tmp_path):
    # The Zoo's own reading and preprocessing, then the model from the processed kwargs
    manager = ExperimentManager(
        _zoo_args(), algo, env_id, str(tmp_path), config=str(CONFIGS / f"{algo}.yml"), seed=0, eval_freq=-1, verbose=0
    )
    raw, saved = manager.read_hyperparameters()
    assert saved["n_timesteps"] == gym.spec(env_id).max_episode_steps
    hyperparams, env_wrapper, callbacks, vec_env_wrapper = manager._preprocess_hyperparams(raw)
    assert env_wrapper is None  # the reactive bonuses are VecEnv wrappers (vec_env_wrapper)
    manager.vec_env_wrapper = vec_env_wrapper
    assert manager.n_timesteps == gym.spec(env_id).max_episode_steps
    assert any(isinstance(callback, CoverageCallback) for callback in callbacks)
    env = manager.create_envs(1, no_log=True)
    try:
        model = ALGOS[algo](env=env, seed=0, device="cpu", **hyperparams)
        if algo in BAE_FILES:
            assert model.horizon == PAPER_SETTINGS[env_id]["horizon"]
            assert model.learning_starts == PAPER_SETTINGS[env_id]["learning_starts"]
            assert type(model.dynamics).__name__.lower().startswith(BAE_FILES[algo].replace("_", ""))
        bonus = {"ppo_l2": PredictionErrorBonus, "ppo_vime": VIMEBonus}.get(algo)
        if bonus is not None:
            assert isinstance(model.get_env(), bonus)
            assert any(isinstance(callback, IntrinsicRewardLogger) for callback in callbacks)
    finally:
        env.close()


def test_default_conf_file():
    argv = with_default_conf_file(["--algo", "ppo_vime", "--env", "sb3_bae/Unichain-v0"])
    assert argv[-2:] == ["--conf-file", str(CONFIGS / "ppo_vime.yml")]
    assert with_default_conf_file(["--algo=bae_ppo", "--env=sb3_bae/Unichain-v0"])[-1] == str(CONFIGS / "bae_ppo.yml")
    # Every spelling of the flag that the Zoo's parser accepts counts as given (--conf is an abbreviation)
    for flag in (["-conf", "other.yml"], ["--conf-file", "other.yml"], ["--conf", "other.yml"], ["--conf-file=other.yml"]):
        explicit = ["--algo", "ppo", *flag]
        assert with_default_conf_file(explicit) == explicit
    assert with_default_conf_file(["--algo", "a2c"]) == ["--algo", "a2c"]  # no file of ours: the Zoo's default
    # The Zoo's own ppo keeps the Zoo's file on an env ours has no entry for (the Zoo's default env included)
    assert with_default_conf_file(["--algo", "ppo", "--env", "CartPole-v1"]) == ["--algo", "ppo", "--env", "CartPole-v1"]
    assert with_default_conf_file(["--algo", "ppo"]) == ["--algo", "ppo"]
    assert with_default_conf_file(["--algo", "ppo", "--env", "sb3_bae/Unichain-v0"])[-1] == str(CONFIGS / "ppo.yml")
    # Our own algorithms always get our file: the Zoo then says which env it lacks
    assert with_default_conf_file(["--algo", "bae_ppo", "--env", "Pendulum-v1"])[-1] == str(CONFIGS / "bae_ppo.yml")


def test_configs_ship_with_the_package():
    # A non-editable install has the YAML files as package data, next to the module that finds them
    parser = configparser.ConfigParser()
    parser.read(ROOT / "setup.cfg")
    assert "zoo/hyperparams/*.yml" in parser["options.package_data"]["sb3_bae"]
    assert CONFIGS.is_dir() and sorted(path.stem for path in CONFIGS.glob("*.yml")) == sorted(ZOO_METHODS)


def test_console_scripts():
    parser = configparser.ConfigParser()
    parser.read(ROOT / "setup.cfg")
    lines = [line.strip() for line in parser["options.entry_points"]["console_scripts"].splitlines() if line.strip()]
    scripts = dict(line.split(" = ") for line in lines)
    assert set(scripts) == {"sb3-bae-train", "sb3-bae-enjoy", "sb3-bae-suite"}
    for target in scripts.values():
        module, function = target.split(":")
        assert callable(getattr(importlib.import_module(module), function))


def _run(args, cwd):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=120)


def _tiny_hyperparams(algo):
    return ["--hyperparams", *TINY_BAE] if algo in BAE_FILES else []


@pytest.mark.parametrize("algo", sorted(ZOO_METHODS))
def test_train_command(algo, tmp_path):
    args = ["-m", "sb3_bae.train", "--algo", algo, "--env", "sb3_bae/Unichain-v0", "-n", "8", "--seed", "0", "-f", "logs"]
    if algo in BAE_FILES:
        args += ["--conf-file", str(CONFIGS / f"{algo}.yml"), "--tensorboard-log", "runs", "--eval-freq", "6"]
        args += ["--eval-episodes", "1", *_tiny_hyperparams(algo)]
    done = _run(args, tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    run = tmp_path / "logs" / algo / "sb3_bae-Unichain-v0_1"
    assert (run / "sb3_bae-Unichain-v0.zip").is_file()
    # The Zoo dumps an OrderedDict
    saved = dict(yaml.unsafe_load((run / "sb3_bae-Unichain-v0" / "config.yml").read_text()))
    if algo == "ppo":  # the default config file was picked up (pi-Entropy)
        assert saved["ent_coef"] == ENTROPY_COEF
    if algo in BAE_FILES:
        assert saved["horizon"] == 4  # --hyperparams overrides the file
        assert list((tmp_path / "runs" / "sb3_bae-Unichain-v0").glob("BAEPPO_1/events.out.tfevents.*"))
        assert (run / "evaluations.npz").is_file()
        loaded = BAEPPO.load(run / "sb3_bae-Unichain-v0.zip")
        assert loaded.horizon == 4 and loaded.num_timesteps == 8
    if algo in ("bae_ppo", "random"):
        enjoy = _run(
            ["-m", "sb3_bae.enjoy", "--algo", algo, "--env", "sb3_bae/Unichain-v0", "-f", "logs", "-n", "5", "--no-render"],
            tmp_path,
        )
        assert enjoy.returncode == 0, enjoy.stderr[-3000:]
        assert "sb3_bae-Unichain-v0.zip" in enjoy.stdout


@pytest.mark.parametrize("algo", ["ppo_l2", "ppo_vime"])
def test_enjoy_runs_the_agent_without_its_bonus(algo):
    # The Zoo builds enjoy's env with the saved vec_env_wrapper: the reported reward must be the env's own
    from rl_zoo3.utils import create_test_env

    from sb3_bae.enjoy import _reporting_env_rewards, without_bonus_wrappers
    from sb3_bae.wrappers.base import IntrinsicRewardVecEnv

    hyperparams = dict(_load(algo)["sb3_bae/Unichain-v0"])
    assert without_bonus_wrappers(hyperparams).get("vec_env_wrapper") is None
    assert "vec_env_wrapper" in hyperparams  # the caller's dict is left as it was
    other = {"vec_env_wrapper": [{"stable_baselines3.common.vec_env.VecMonitor": {}}, *hyperparams["vec_env_wrapper"]]}
    assert without_bonus_wrappers(other)["vec_env_wrapper"] == [{"stable_baselines3.common.vec_env.VecMonitor": {}}]
    create = _reporting_env_rewards(create_test_env)
    env = create("sb3_bae/Unichain-v0", n_envs=1, should_render=False, hyperparams=hyperparams)
    try:
        layer = env
        while layer is not None:  # no bonus anywhere in the chain of wrappers
            assert not isinstance(layer, IntrinsicRewardVecEnv), type(layer)
            layer = getattr(layer, "venv", None)
    finally:
        env.close()


def test_optimize_command(tmp_path):
    storage = tmp_path / "study.log"
    args = ["-m", "sb3_bae.train", "--algo", "bae_ppo", "--env", "sb3_bae/Unichain-v0", "-n", "6", "-f", "logs"]
    args += ["-optimize", "--n-trials", "1", "--n-evaluations", "1", "--eval-episodes", "1", "--storage", str(storage)]
    args += ["--study-name", "tiny", "--sampler", "random", "--pruner", "none", "--no-optim-plots", "--seed", "0"]
    args += ["--hyperparams", "learning_starts:4"]
    done = _run(args, tmp_path)
    try:
        import pandas  # noqa: F401

        assert done.returncode == 0, done.stderr[-3000:]
    except ImportError:
        # The Zoo writes its final report with pandas; the study itself is complete before that
        assert done.returncode == 0 or "pandas" in done.stderr, done.stderr[-3000:]
    study = optuna.load_study(
        study_name="tiny", storage=optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(storage)))
    )
    trials = [trial for trial in study.trials if trial.state == optuna.trial.TrialState.COMPLETE]
    assert len(trials) == 1
    assert set(trials[0].params) == {
        "horizon",
        "n_imagined",
        "eig_coef",
        "planning_epochs",
        "learning_rate",
        "model_train_steps",
    }
