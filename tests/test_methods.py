import pytest

from sb3_bae.experiments.methods import METHODS, Method, get_method, import_object, method_label, zoo_methods
from sb3_bae.experiments.methods_bae import train_bae
from sb3_bae.experiments.methods_reactive import train_ppo, train_random
from sb3_bae.experiments.runner import get_runner
from sb3_bae.experiments.settings import ENTROPY_COEF
from sb3_bae.wrappers import PredictionErrorBonus, VIMEBonus


def test_every_method_loads_its_runner_with_its_kwargs():
    for name, method in METHODS.items():
        assert method.name == name and method.label and method.description
        runner = method.load_runner()
        assert runner.func in (train_bae, train_ppo, train_random)
        assert runner.keywords == dict(method.kwargs)
    assert get_runner("bae_deep_kernel").keywords == {"dynamics": "deep_kernel"}
    assert get_runner("ppo_entropy").keywords == {"ent_coef": ENTROPY_COEF}
    assert import_object(METHODS["ppo_l2"].kwargs["bonus"]) is PredictionErrorBonus
    assert import_object(METHODS["ppo_vime"].kwargs["bonus"]) is VIMEBonus


def test_the_myopic_ablation_differs_only_in_its_horizon():
    for name in ("bae_svgp", "bae_deep_kernel", "bae_ensemble"):
        myopic = METHODS[f"{name}_j5"]
        assert dict(myopic.kwargs) == {**METHODS[name].kwargs, "horizon": 5}
        assert myopic.label == f"{METHODS[name].label} (J=5)" and myopic.zoo_algo is None


def test_labels_and_zoo_algorithms():
    assert [method_label(name) for name in ("random", "ppo_entropy", "ppo_l2", "ppo_vime")] == [
        "Random",
        "pi-Entropy",
        "l2 Error",
        "VIME",
    ]
    assert method_label("not_a_method") == "not_a_method"
    zoo = zoo_methods()
    assert set(zoo) == {"random", "ppo", "ppo_l2", "ppo_vime", "bae_ppo", "bae_ppo_dk", "bae_ppo_ensemble"}
    assert all(zoo[algo].zoo_algo == algo for algo in zoo)
    assert {zoo[algo].dynamics for algo in ("bae_ppo", "bae_ppo_dk", "bae_ppo_ensemble")} == {
        "svgp",
        "deep_kernel",
        "ensemble",
    }


def test_unknown_method_and_frozen_kwargs():
    with pytest.raises(ValueError, match="Unknown method 'dqn'"):
        get_method("dqn")
    method = Method("x", "X", "x", "sb3_bae.experiments.methods_reactive:train_random", {"n_envs": 2})
    with pytest.raises(TypeError):
        method.kwargs["n_envs"] = 3  # type: ignore[index]
    # A run's own kwargs go over the method's
    assert method.load_runner().keywords == {"n_envs": 2}


def test_policy_classes_by_import_path():
    from stable_baselines3.common.torch_layers import FlattenExtractor

    from sb3_bae.common.torch_layers import BoxScalingExtractor
    from sb3_bae.experiments.methods import resolve_classes

    kwargs = {"features_extractor_class": "sb3_bae.common.torch_layers.BoxScalingExtractor", "net_arch": [8]}
    assert resolve_classes(kwargs) == {"features_extractor_class": BoxScalingExtractor, "net_arch": [8]}
    assert resolve_classes({"features_extractor_class": FlattenExtractor})["features_extractor_class"] is FlattenExtractor
    assert resolve_classes(None) == {}
