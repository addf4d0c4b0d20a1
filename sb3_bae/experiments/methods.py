"""
The method table: every method the experiments know, in one place.

A method is a name (what ``--methods`` takes and results files record), the paper's label (tables and
legends), a runner (``"module:function"``, imported only when the method runs) with the keyword arguments that
make it this method, and the RL Zoo algorithm that trains it from a YAML file, if any. The suite, the
aggregation, the dashboards and the Zoo configs all read this table.

A runner has the signature ``runner(env_id, seed, total_timesteps, callback, env_kwargs, **kwargs) -> dict``: it
builds the env and the model, calls ``model.learn(total_timesteps, callback=callback)`` and returns extra
per-run information (the seconds per phase, ...). A run's ``method_kwargs`` go over the method's own ``kwargs``.
"""

import dataclasses
import importlib
from collections.abc import Callable, Mapping
from functools import partial
from types import MappingProxyType
from typing import Any

from sb3_bae.experiments.settings import ENTROPY_COEF

__all__ = [
    "METHODS",
    "Method",
    "Runner",
    "get_method",
    "import_object",
    "method_label",
    "resolve_classes",
    "zoo_methods",
]

Runner = Callable[..., dict[str, Any]]


def import_object(path: str) -> Any:
    """
    :param path: ``"package.module:name"`` or ``"package.module.name"``
    :return: the object it names
    """
    module_name, _, name = path.rpartition(":") if ":" in path else path.rpartition(".")
    return getattr(importlib.import_module(module_name), name)


def resolve_classes(policy_kwargs: Mapping[str, Any] | None) -> dict[str, Any]:
    """
    ``policy_kwargs`` with the classes named by import path imported, so that a suite's JSON
    ``--method-kwargs`` can name one (``{"features_extractor_class": "sb3_bae.common.torch_layers.BoxScalingExtractor"}``).

    :param policy_kwargs: SB3 policy keyword arguments, or None
    :return: a new dict; every ``*_class`` value given as a string is replaced by the object it names
    """
    return {
        key: import_object(value) if key.endswith("_class") and isinstance(value, str) else value
        for key, value in (policy_kwargs or {}).items()
    }


@dataclasses.dataclass(frozen=True)
class Method:
    """
    One method of the experiments.

    :param name: the identifier (``--methods``, results files, folder names)
    :param label: the paper's name, for tables and legends
    :param description: one line for the Zoo YAML headers and the docs
    :param runner: ``"module:function"`` of the runner
    :param kwargs: the runner keyword arguments that make this method (e.g. ``{"dynamics": "svgp"}``)
    :param zoo_algo: the RL Zoo algorithm name (``sb3_bae/zoo/hyperparams/<zoo_algo>.yml``), ``None`` for no YAML
    """

    name: str
    label: str
    description: str
    runner: str
    kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    zoo_algo: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "kwargs", MappingProxyType(dict(self.kwargs)))

    @property
    def dynamics(self) -> str | None:
        """The dynamics model of a BAE method, ``None`` for the others."""
        return self.kwargs.get("dynamics")

    def load_runner(self) -> Runner:
        """
        :return: the runner with this method's keyword arguments bound (a run's own kwargs still override them)
        """
        return partial(import_object(self.runner), **self.kwargs)


_BAE = "sb3_bae.experiments.methods_bae:train_bae"
_PPO = "sb3_bae.experiments.methods_reactive:train_ppo"

METHODS: dict[str, Method] = {
    method.name: method
    for method in [
        Method(
            "random",
            "Random",
            "Random (uniform actions)",
            "sb3_bae.experiments.methods_reactive:train_random",
            zoo_algo="random",
        ),
        Method(
            "ppo_entropy",
            "pi-Entropy",
            "pi-Entropy (PPO with an entropy bonus)",
            _PPO,
            {"ent_coef": ENTROPY_COEF},
            zoo_algo="ppo",
        ),
        Method(
            "ppo_l2",
            "l2 Error",
            "l2 Error (PPO + PredictionErrorBonus)",
            _PPO,
            {"bonus": "sb3_bae.wrappers.PredictionErrorBonus"},
            zoo_algo="ppo_l2",
        ),
        Method(
            "ppo_vime", "VIME", "VIME (PPO + VIMEBonus)", _PPO, {"bonus": "sb3_bae.wrappers.VIMEBonus"}, zoo_algo="ppo_vime"
        ),
        Method("bae_svgp", "BAE GP", "BAE GP (BAEPPO with an SVGP)", _BAE, {"dynamics": "svgp"}, zoo_algo="bae_ppo"),
        Method(
            "bae_deep_kernel",
            "BAE DK",
            "BAE DK (BAEPPO with a deep-kernel SVGP)",
            _BAE,
            {"dynamics": "deep_kernel"},
            zoo_algo="bae_ppo_dk",
        ),
        Method(
            "bae_ensemble",
            "BAE DeepEns",
            "BAE DeepEns (BAEPPO with a deep ensemble, pairwise-KL gain)",
            _BAE,
            {"dynamics": "ensemble"},
            zoo_algo="bae_ppo_ensemble",
        ),
        Method("bae_exact_gp", "BAE ExactGP", "BAE ExactGP (BAEPPO with an exact GP)", _BAE, {"dynamics": "exact_gp"}),
        # The myopic ablation of the paper's Mountain Car experiment (section 5.2): J=5 instead of the env's J
        Method("bae_svgp_j5", "BAE GP (J=5)", "BAE GP with a 5-step horizon", _BAE, {"dynamics": "svgp", "horizon": 5}),
        Method(
            "bae_deep_kernel_j5",
            "BAE DK (J=5)",
            "BAE DK with a 5-step horizon",
            _BAE,
            {"dynamics": "deep_kernel", "horizon": 5},
        ),
        Method(
            "bae_ensemble_j5",
            "BAE DeepEns (J=5)",
            "BAE DeepEns with a 5-step horizon",
            _BAE,
            {"dynamics": "ensemble", "horizon": 5},
        ),
    ]
}


def get_method(name: str) -> Method:
    """
    :param name: a key of ``METHODS``
    :return: the method
    :raises ValueError: for an unknown name, listing the known ones
    """
    if name not in METHODS:
        raise ValueError(f"Unknown method {name!r}, expected one of {sorted(METHODS)}")
    return METHODS[name]


def method_label(name: str) -> str:
    """
    :param name: a method name
    :return: its label, or the name itself for a method not in the table
    """
    method = METHODS.get(name)
    return name if method is None else method.label


def zoo_methods() -> dict[str, Method]:
    """
    :return: Zoo algorithm name -> method, for the methods that have a YAML file
    """
    return {method.zoo_algo: method for method in METHODS.values() if method.zoo_algo is not None}
