"""
Stable-Baselines3's generic tests, applied to BAEPPO and to the reactive bonus wrappers: save / load (to a
path, to a ``BytesIO``, onto another env and device), ``get_parameters`` / ``set_parameters``, seeded runs
that are bit-identical in separate processes, action spaces, ``VecNormalize``, ``SubprocVecEnv``, the
evaluation and checkpoint callbacks, deterministic ``predict``, and the wrappers under PPO, A2C and SAC
(SB3's ``tests/test_save_load.py``, ``test_deterministic.py``, ``test_spaces.py``, ``test_callbacks.py``,
``test_vec_normalize.py``, ``test_predict.py``). Also the ``ValueError`` of every bad argument of the dynamics
factory (issue 11).

Every run is tiny (a few real steps, a few inducing points, 3-step imagination) so that the file runs in
seconds.
"""

import io
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import A2C, PPO, SAC
from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

import sb3_bae  # noqa: F401  (registers the environments)
from sb3_bae import BAEPPO
from sb3_bae.common.info_keys import EXTRINSIC_REWARD, INTRINSIC_REWARD
from sb3_bae.dynamics import make_dynamics
from sb3_bae.wrappers import IntrinsicRewardLogger, PredictionErrorBonus, VIMEBonus

ROOT = Path(__file__).resolve().parents[1]
UNICHAIN = "sb3_bae/Unichain-v0"
N_TIMESTEPS = 12
TINY = {
    "n_steps": 8,
    "batch_size": 8,
    "n_epochs": 1,
    "learning_starts": 4,
    "horizon": 3,
    "n_imagined": 2,
    "model_train_steps": 2,
    "planning_epochs": 1,
    "dynamics": "svgp",
    "dynamics_kwargs": {"n_inducing": 4},
}


class BoxActionEnv(gym.Env):
    """A point in the unit square pushed by a Box action of any flat shape (the action, cycled to 2-d, is the move)."""

    observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def __init__(self, action_shape: tuple[int, ...] = (1,)) -> None:
        self.action_space = spaces.Box(-1.0, 1.0, action_shape, np.float32)
        self.state = np.zeros(2, dtype=np.float32)
        self.n_steps = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.state = self.np_random.uniform(-0.5, 0.5, 2).astype(np.float32)
        self.n_steps = 0
        return self.state.copy(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        move = np.resize(np.asarray(action, dtype=np.float32).reshape(-1), 2)
        self.state = np.clip(self.state + 0.1 * move, -1.0, 1.0).astype(np.float32)
        self.n_steps += 1
        return self.state.copy(), -float(np.linalg.norm(self.state)), False, self.n_steps >= 10, {}


def tiny_bae(env, seed: int = 0, **overrides) -> BAEPPO:
    return BAEPPO("MlpPolicy", env, seed=seed, device="cpu", **{**TINY, **overrides})


def observations(env_id: str, n: int = 5, seed: int = 0) -> np.ndarray:
    space = gym.make(env_id).observation_space
    space.seed(seed)
    return np.stack([space.sample() for _ in range(n)])


def assert_same(left, right, path: str = "") -> None:
    """Bit-identical nested state (dicts, lists, tensors, arrays, numbers)."""
    if isinstance(left, dict):
        assert left.keys() == right.keys(), path
        for key in left:
            assert_same(left[key], right[key], f"{path}/{key}")
    elif isinstance(left, (list, tuple)):
        assert len(left) == len(right), path
        for i, (a, b) in enumerate(zip(left, right)):
            assert_same(a, b, f"{path}[{i}]")
    elif isinstance(left, th.Tensor):
        assert left.dtype == right.dtype and left.shape == right.shape and th.equal(left, right), path
    elif isinstance(left, np.ndarray):
        np.testing.assert_array_equal(left, right, err_msg=path)
    else:
        assert left == right, path


def differs(left, right) -> bool:
    try:
        assert_same(left, right)
    except AssertionError:
        return True
    return False


# -- save / load (SB3's test_save_load.py) ------------------------------------------------------------------


@pytest.mark.parametrize("env_id", [UNICHAIN, "Pendulum-v1"])
def test_save_load_path_and_bytesio(env_id, tmp_path):
    model = tiny_bae(env_id).learn(N_TIMESTEPS)
    obs = observations(env_id)
    actions, _ = model.predict(obs, deterministic=True)
    params = model.get_parameters()
    dataset = model.transition_dataset.state_dict()

    path = tmp_path / "bae.zip"
    model.save(path)
    buffer = io.BytesIO()
    model.save(buffer)
    buffer.seek(0)
    for loaded in (BAEPPO.load(path, device="cpu"), BAEPPO.load(buffer, device="cpu")):
        assert_same(loaded.get_parameters(), params)
        assert_same(loaded.transition_dataset.state_dict(), dataset)
        assert loaded.num_timesteps == model.num_timesteps and loaded.horizon == model.horizon
        np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], actions)

    # Training goes on from where it stopped, on the same data
    loaded = BAEPPO.load(path, env=make_vec_env(env_id, n_envs=1, seed=1), device="cpu")
    loaded.learn(4, reset_num_timesteps=False)
    assert loaded.num_timesteps > model.num_timesteps
    assert len(loaded.transition_dataset) == loaded.num_timesteps


def test_get_and_set_parameters(tmp_path):
    model = tiny_bae(UNICHAIN).learn(N_TIMESTEPS)
    other = tiny_bae(UNICHAIN, seed=1)
    obs = observations(UNICHAIN)
    params = model.get_parameters()
    assert {"policy", "policy.optimizer", "dynamics", "dynamics.optimizer"} <= set(params)
    assert differs(other.get_parameters()["policy"], params["policy"])

    other.set_parameters(params, exact_match=True)
    assert_same(other.get_parameters(), params)
    np.testing.assert_array_equal(other.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    # The dynamics model was set too: the same predictions
    inputs = th.as_tensor(obs, dtype=th.float32)
    actions = th.zeros(len(obs), dtype=th.long)
    with th.no_grad():
        th.testing.assert_close(other.dynamics.predict(inputs, actions).mean, model.dynamics.predict(inputs, actions).mean)

    # From a saved file, and SB3's exact_match on a partial dict
    path = tmp_path / "bae.zip"
    model.save(path)
    fresh = tiny_bae(UNICHAIN, seed=2)
    fresh.set_parameters(str(path), exact_match=True)
    assert_same(fresh.get_parameters(), params)
    partial = {"policy": params["policy"]}
    with pytest.raises(ValueError):
        fresh.set_parameters(partial, exact_match=True)
    fresh.set_parameters(partial, exact_match=False)


def test_load_onto_another_env_and_device(tmp_path):
    model = tiny_bae(UNICHAIN).learn(N_TIMESTEPS)
    path = tmp_path / "bae.zip"
    model.save(path)
    env = make_vec_env(UNICHAIN, n_envs=2, seed=3)
    loaded = BAEPPO.load(path, env=env, device="cpu")
    assert loaded.device == th.device("cpu") and loaded.n_envs == 2
    assert all(p.device.type == "cpu" for p in [*loaded.policy.parameters(), *loaded.dynamics.parameters()])
    loaded.learn(8, reset_num_timesteps=False)
    assert len(loaded.transition_dataset) == loaded.num_timesteps >= N_TIMESTEPS + 8

    # SB3 refuses an env whose spaces differ from the saved ones
    with pytest.raises(ValueError, match="spaces do not match"):
        BAEPPO.load(path, env=make_vec_env("CartPole-v1", n_envs=1))
    if th.cuda.is_available():
        on_gpu = BAEPPO.load(path, device="cuda")
        assert all(p.device.type == "cuda" for p in on_gpu.dynamics.parameters())


# -- determinism (SB3's test_deterministic.py), in separate processes ----------------------------------------

_SEEDED_RUN = f"""
import json, sys
import torch as th
th.set_num_threads(1)
import sb3_bae
from sb3_bae import BAEPPO
out, env_id, seed, settings = sys.argv[1], sys.argv[2], int(sys.argv[3]), json.loads(sys.argv[4])
model = BAEPPO("MlpPolicy", env_id, seed=seed, device="cpu", **settings).learn({N_TIMESTEPS})
th.save({{"parameters": model.get_parameters(), "dataset": model.transition_dataset.state_dict()}}, out)
"""


def _start_seeded_run(out: Path, env_id: str, seed: int) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONHASHSEED": "0"}
    command = [sys.executable, "-c", _SEEDED_RUN, str(out), env_id, str(seed), json.dumps(TINY)]
    return subprocess.Popen(command, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


@pytest.mark.parametrize("env_id", [UNICHAIN, "Pendulum-v1"])
def test_seeded_runs_are_bit_identical_in_separate_processes(env_id, tmp_path):
    runs = [_start_seeded_run(tmp_path / f"run{i}.pt", env_id, seed=0) for i in range(2)]
    for run in runs:
        output, _ = run.communicate(timeout=300)
        assert run.returncode == 0, output[-3000:]
    first, second = (th.load(tmp_path / f"run{i}.pt", weights_only=False) for i in range(2))
    assert len(first["dataset"]["observations"]) == N_TIMESTEPS
    assert_same(first, second)
    # Not vacuous: another seed gives another run
    other = tiny_bae(env_id, seed=1).learn(N_TIMESTEPS)
    assert differs(other.get_parameters()["policy"], first["parameters"]["policy"])


# -- action spaces (SB3's test_spaces.py) and predict (test_predict.py) -------------------------------------


@pytest.mark.parametrize(
    "make_env",
    [
        pytest.param(lambda: gym.make(UNICHAIN), id="Discrete-Unichain"),
        pytest.param(lambda: gym.make("CartPole-v1"), id="Discrete-CartPole"),
        pytest.param(lambda: gym.make("Pendulum-v1"), id="Box1-Pendulum"),
        pytest.param(lambda: BoxActionEnv((1,)), id="Box1"),
        pytest.param(lambda: BoxActionEnv((3,)), id="Box3"),
    ],
)
def test_action_spaces(make_env):
    env = make_env()
    model = tiny_bae(DummyVecEnv([lambda: env])).learn(N_TIMESTEPS)
    assert model.n_planning_updates > 0
    obs = np.stack([env.observation_space.sample() for _ in range(4)])
    actions, state = model.predict(obs, deterministic=True)
    assert state is None and actions.shape == (4, *env.action_space.shape)
    assert all(env.action_space.contains(action.astype(env.action_space.dtype)) for action in actions)
    single, _ = model.predict(obs[0], deterministic=True)
    assert single.shape == env.action_space.shape


@pytest.mark.parametrize(
    "action_space", [spaces.Box(-1.0, 1.0, (2, 2), np.float32), spaces.MultiDiscrete([2, 2]), spaces.MultiBinary(2)]
)
def test_unsupported_action_spaces_raise(action_space):
    env = BoxActionEnv()
    env.action_space = action_space
    with pytest.raises(ValueError, match="action"):
        tiny_bae(DummyVecEnv([lambda: env]))


@pytest.mark.parametrize("env_id", [UNICHAIN, "Pendulum-v1"])
def test_predict_deterministic(env_id):
    model = tiny_bae(env_id)
    obs = observations(env_id, n=8)
    before, _ = model.predict(obs, deterministic=True)  # before any learning too
    model.learn(N_TIMESTEPS)
    first, _ = model.predict(obs, deterministic=True)
    for _ in range(3):
        np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], first)
    assert before.shape == first.shape
    # deterministic=True is the mode of the policy's distribution (clipped to the Box for continuous actions)
    with th.no_grad():
        mode = model.policy.get_distribution(th.as_tensor(obs)).mode().numpy()
    space = model.action_space
    expected = np.clip(mode, space.low, space.high) if isinstance(space, spaces.Box) else mode
    np.testing.assert_allclose(first, expected)


# -- VecNormalize and SubprocVecEnv -----------------------------------------------------------------------


def test_vec_normalize(tmp_path):
    venv = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=0), norm_reward=True)
    model = tiny_bae(venv).learn(N_TIMESTEPS)
    assert model.get_vec_normalize_env() is venv
    # The dynamics model learns in the policy's (normalised) units
    assert th.isfinite(model.transition_dataset.observations).all()
    model.save(tmp_path / "bae.zip")
    venv.save(tmp_path / "vec_normalize.pkl")

    loaded_venv = VecNormalize.load(tmp_path / "vec_normalize.pkl", make_vec_env("Pendulum-v1", n_envs=1, seed=0))
    loaded_venv.training = False
    loaded = BAEPPO.load(tmp_path / "bae.zip", env=loaded_venv, device="cpu")
    raw = observations("Pendulum-v1")
    np.testing.assert_allclose(loaded_venv.normalize_obs(raw), venv.normalize_obs(raw))
    obs = venv.normalize_obs(raw)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    loaded.learn(4, reset_num_timesteps=False)


def test_subproc_vec_env():
    # "module:id": SubprocVecEnv's forkserver workers have not imported sb3_bae, which registers the ids
    venv = make_vec_env(f"sb3_bae:{UNICHAIN}", n_envs=2, seed=0, vec_env_cls=SubprocVecEnv)
    try:
        model = tiny_bae(venv, n_steps=4, batch_size=8).learn(N_TIMESTEPS)
        assert model.num_timesteps >= N_TIMESTEPS and model.num_timesteps % 2 == 0
        assert len(model.transition_dataset) == model.num_timesteps
        assert model.n_planning_updates > 0
    finally:
        venv.close()


# -- callbacks (SB3's test_callbacks.py) ----------------------------------------------------------------------


def test_eval_and_checkpoint_callbacks(tmp_path):
    eval_env = make_vec_env("Pendulum-v1", n_envs=1, seed=1)
    evaluation = EvalCallback(
        eval_env, eval_freq=6, n_eval_episodes=1, best_model_save_path=tmp_path / "best", log_path=tmp_path / "eval"
    )
    checkpoint = CheckpointCallback(save_freq=6, save_path=tmp_path / "checkpoints", name_prefix="bae")
    model = tiny_bae("Pendulum-v1")
    model.learn(N_TIMESTEPS, callback=CallbackList([evaluation, checkpoint]))

    log = np.load(tmp_path / "eval" / "evaluations.npz")
    assert list(log["timesteps"]) == [6, 12] and log["results"].shape == (2, 1)
    assert math.isfinite(evaluation.best_mean_reward)
    assert BAEPPO.load(tmp_path / "best" / "best_model.zip").num_timesteps in (6, 12)
    saved = sorted(path.name for path in (tmp_path / "checkpoints").iterdir())
    assert saved == ["bae_12_steps.zip", "bae_6_steps.zip"]
    halfway = BAEPPO.load(tmp_path / "checkpoints" / "bae_6_steps.zip")
    # A step's transition is stored before callbacks see it (unlike SB3's collect_rollouts, whose replay
    # buffer a checkpoint then misses the last transition of): a checkpoint holds every real transition
    assert halfway.num_timesteps == 6 and len(halfway.transition_dataset) == 6


# -- the reactive wrappers under PPO, A2C and SAC -----------------------------------------------------------

ALGOS = {
    PPO: {"n_steps": 4, "batch_size": 4, "n_epochs": 1},
    A2C: {"n_steps": 4},
    SAC: {"learning_starts": 4, "batch_size": 4, "buffer_size": 100, "train_freq": 1, "gradient_steps": 1},
}
WRAPPERS = [PredictionErrorBonus, VIMEBonus]


@pytest.mark.parametrize("wrapper_class", WRAPPERS, ids=lambda cls: cls.__name__)
@pytest.mark.parametrize("algo", list(ALGOS), ids=lambda cls: cls.__name__)
@pytest.mark.parametrize("env_id", ["Pendulum-v1", "CartPole-v1"])
def test_reactive_wrappers_under_sb3_algorithms(env_id, algo, wrapper_class, tmp_path):
    if algo is SAC and env_id == "CartPole-v1":
        pytest.skip("SAC needs a Box action space")
    venv = wrapper_class(make_vec_env(env_id, n_envs=1, seed=0), learning_starts=4, batch_size=4, seed=0)
    model = algo("MlpPolicy", venv, seed=0, device="cpu", **ALGOS[algo])
    seen = []

    class Infos(IntrinsicRewardLogger):
        def _on_step(self) -> bool:
            seen.extend(self.locals["infos"])
            return super()._on_step()

    model.learn(N_TIMESTEPS, callback=Infos())
    assert venv.num_timesteps == model.num_timesteps == N_TIMESTEPS
    assert venv.n_model_updates > 0 and math.isfinite(venv.model_loss)
    assert len(seen) == N_TIMESTEPS and all(EXTRINSIC_REWARD in info and INTRINSIC_REWARD in info for info in seen)
    assert any(info[INTRINSIC_REWARD] != 0.0 for info in seen)  # the bonus is on once the model trained

    obs = observations(env_id)
    actions, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "model.zip")
    venv.save(str(tmp_path / "wrapper.pt"))
    loaded = algo.load(tmp_path / "model.zip", env=venv, device="cpu")
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], actions)
    loaded.learn(4, reset_num_timesteps=False)
    assert venv.num_timesteps == N_TIMESTEPS + 4


def test_wrapper_over_subproc_under_vec_normalize():
    # The documented order: Monitor -> SubprocVecEnv -> bonus wrapper -> VecNormalize
    inner = make_vec_env("Pendulum-v1", n_envs=2, seed=0, vec_env_cls=SubprocVecEnv)
    try:
        bonus = PredictionErrorBonus(inner, learning_starts=4, batch_size=4, seed=0)
        venv = VecNormalize(bonus)
        model = PPO("MlpPolicy", venv, n_steps=4, batch_size=8, n_epochs=1, seed=0, device="cpu")
        model.learn(16)
        assert bonus.num_timesteps == 16 and bonus.n_model_updates > 0
        assert venv.ret_rms.count > 1
    finally:
        inner.close()


# -- the dynamics factory's arguments (issue 11) --------------------------------------------------------------

OBS_SPACE = spaces.Box(-1.0, 1.0, (2,), np.float32)
FACTORY_ACTION_SPACES = [spaces.Discrete(3), spaces.Box(-1.0, 1.0, (2,), np.float32)]


@pytest.mark.parametrize(
    ("name", "kwargs", "argument"),
    [
        ("svgp", {"n_inducng": 4}, "n_inducng"),  # unknown: a ValueError, not a TypeError
        ("svgp", {"n_inducing": 2.7}, "n_inducing"),  # would be truncated
        ("svgp", {"n_inducing": 0}, "n_inducing"),
        ("svgp", {"batch_size": True}, "batch_size"),
        ("svgp", {"learning_rate": float("nan")}, "learning_rate"),
        ("svgp", {"learning_rate": -0.01}, "learning_rate"),
        ("svgp", {"jitter": -1e-6}, "jitter"),
        ("svgp", {"kernel": 3}, "kernel"),
        ("exact_gp", {"noise": 0.0}, "noise"),
        ("exact_gp", {"lengthscale": float("inf")}, "lengthscale"),
        ("exact_gp", {"max_points": -5}, "max_points"),
        ("deep_kernel", {"hidden_sizes": (32, 0)}, "hidden_sizes"),
        ("deep_kernel", {"hidden_sizes": 32}, "hidden_sizes"),
        ("deep_kernel", {"dropout": -0.1}, "dropout"),
        ("deep_kernel", {"activation_fn": "relu"}, "activation_fn"),
        ("ensemble", {"n_members": 1.5}, "n_members"),
        ("ensemble", {"bootstrap": "yes"}, "bootstrap"),
        ("ensemble", {"weight_decay": -1.0}, "weight_decay"),
        ("bnn", {"noise_std": -1.0}, "noise_std"),
        ("bnn", {"prior_std": 0.0}, "prior_std"),
        ("gp", {}, "gp"),
    ],
)
@pytest.mark.parametrize(
    "action_space", [spaces.Discrete(3), spaces.Box(-1.0, 1.0, (2,), np.float32)], ids=["Discrete", "Box"]
)
def test_make_dynamics_bad_arguments(name, kwargs, argument, action_space):
    with pytest.raises(ValueError, match=argument):
        make_dynamics(name, OBS_SPACE, action_space, **kwargs)


@pytest.mark.parametrize(
    ("name", "kwargs"),
    [
        ("svgp", {"n_inducing": np.int64(4), "learning_rate": 1}),
        ("exact_gp", {"max_points": 10, "noise": 0.5}),
        ("deep_kernel", {"hidden_sizes": [8], "n_inducing": 4, "activation_fn": th.nn.ReLU}),
        ("ensemble", {"n_members": 2, "bootstrap": np.True_, "hidden_sizes": (8,)}),
        ("bnn", {"noise_std": None}),
        ("bnn", {"noise_std": 0.5, "hidden_sizes": (8,)}),
    ],
)
def test_make_dynamics_good_arguments(name, kwargs):
    model = make_dynamics(name, OBS_SPACE, spaces.Discrete(3), **kwargs)
    assert model.obs_dim == 2


def test_bad_dynamics_kwargs_through_bae_ppo():
    with pytest.raises(ValueError, match="n_inducing"):
        BAEPPO("MlpPolicy", UNICHAIN, dynamics="svgp", dynamics_kwargs={"n_inducing": -3})
    with pytest.raises(ValueError, match="n_inducng"):
        BAEPPO("MlpPolicy", UNICHAIN, dynamics="svgp", dynamics_kwargs={"n_inducng": 3})
