import json

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from matplotlib.image import imread
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from sb3_bae.bae import BAEPPO
from sb3_bae.experiments import belief_profile, unichain_profile
from sb3_bae.experiments.belief_profile import (
    COLORBAR_WIDTH,
    PANEL_SIZE,
    BeliefMapCallback,
    belief_map,
    belief_run,
    main,
    plot_belief,
)

MOUNTAIN_CAR = "sb3_bae/MountainCarSparse-v0"
TINY = {
    "horizon": 3,
    "n_imagined": 2,
    "model_train_steps": 2,
    "planning_epochs": 1,
    "learning_starts": 5,
    "dynamics_kwargs": {"n_inducing": 4},
}


class Line(gym.Env):
    """A 1-d random walk on [-1, 1], pushed left or right."""

    observation_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.x = np.zeros(1, dtype=np.float32)
        return self.x.copy(), {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        noise = self.np_random.normal(0.0, 0.01)
        self.x = np.clip(self.x + 0.1 * (2 * int(action) - 1) + noise, -1.0, 1.0).astype(np.float32)
        return self.x.copy(), 0.0, False, False, {}


def _expected_gain(model: BAEPPO, points: np.ndarray, action: int) -> np.ndarray:
    obs = th.as_tensor(points.reshape(-1, points.shape[-1]), dtype=th.float32)
    return model.dynamics.information_gain(obs, th.full((obs.shape[0],), action)).numpy().reshape(points.shape[:-1])


def test_cli_writes_pngs_and_tensorboard_images_at_the_chosen_steps(tmp_path, capsys) -> None:
    out, logs = tmp_path / "png", tmp_path / "tb"
    args = ["--env", MOUNTAIN_CAR, "--dynamics", "svgp", "--steps", "12", "--at", "3", "8", "12", "--resolution", "5"]
    args += ["--out", str(out), "--tensorboard-log", str(logs), "--dim-names", "position", "velocity"]
    with pytest.warns(UserWarning, match=r"steps \[3\] are in the warm-up"):
        main([*args, "--action-names", "left", "none", "right", "--method-kwargs", json.dumps(TINY)])
    assert "belief_step12.png" in capsys.readouterr().out
    # Step 3 is in the warm-up (no plan yet): skipped
    assert sorted(path.name for path in out.iterdir()) == ["belief_step12.png", "belief_step8.png"]
    height, width = round(PANEL_SIZE[1] * 100), round((3 * PANEL_SIZE[0] + COLORBAR_WIDTH) * 100)
    assert imread(out / "belief_step8.png").shape[:2] == (height, width)
    (run,) = logs.iterdir()
    events = EventAccumulator(str(run), size_guidance={"images": 0}).Reload()
    assert "bae/belief" in events.Tags()["images"]
    images = events.Images("bae/belief")
    assert [image.step for image in images] == [8, 12]
    assert (images[0].height, images[0].width) == (height, width)
    assert "bae/belief" not in events.Tags()["scalars"]


def test_the_grid_gain_is_the_models_information_gain_at_the_grid_points(tmp_path) -> None:
    callback = BeliefMapCallback(every=4, resolution=7, folder=tmp_path)
    belief_run(MOUNTAIN_CAR, "svgp", seed=0, steps=12, callback=callback, **TINY)
    model = callback.model
    assert isinstance(model, BAEPPO)
    assert [belief.step for belief in callback.maps] == [8, 12] and len(callback.paths) == 2
    last = callback.maps[-1]
    # Mountain Car's bounds are finite: the grid spans them
    assert np.allclose([last.grid[0][[0, -1]], last.grid[1][[0, -1]]], [[-1.2, 0.6], [-0.07, 0.07]])
    assert last.information_gain.shape == (3, 7, 7) and np.all(last.information_gain >= 0)
    points = np.stack(np.meshgrid(last.grid[0], last.grid[1]), axis=-1)  # [i, j] = (x_j, y_i)
    for action in range(3):
        assert np.allclose(last.information_gain[action], _expected_gain(model, points, action), rtol=1e-5, atol=1e-7)
    assert last.imagined is not None and last.imagined.shape == (3, 2, 2) and last.imagined_starts.shape == (3, 2)
    assert len(last.visited) == 12 and last.action_names == ["0", "1", "2"]
    # A chosen range, fixed state and action subset
    state = np.array([-0.5, 0.0], dtype=np.float32)
    chosen = belief_map(model, state, dims=(1, 0), ranges=[(-0.01, 0.01), (-0.6, -0.4)], resolution=3, actions=[2])
    assert chosen.information_gain.shape == (1, 3, 3)
    points = chosen.grid_points()
    assert np.allclose(points[0, :, 1], [-0.01, 0.0, 0.01]) and np.allclose(points[:, 0, 0], [-0.6, -0.5, -0.4])
    assert np.allclose(chosen.information_gain[0], _expected_gain(model, points, 2), rtol=1e-5, atol=1e-7)


def test_an_env_with_more_dimensions_draws_the_chosen_slice(tmp_path) -> None:
    # CartPole: (x, velocity, angle, angular velocity); the velocity is unbounded, the angle bounded
    callback = BeliefMapCallback(at=[10], dims=(1, 2), resolution=4, folder=tmp_path)
    belief_run("CartPole-v1", "svgp", seed=0, steps=10, callback=callback, **TINY)
    (belief,) = callback.maps
    assert belief.information_gain.shape == (2, 4, 4)
    velocity, angle = belief.grid
    assert np.allclose(angle[[0, -1]], [-0.2095 * 2, 0.2095 * 2], atol=1e-3)
    assert velocity[0] <= belief.visited[:, 1].min() and velocity[-1] >= belief.visited[:, 1].max()
    points = belief.grid_points()
    assert np.all(points[..., [0, 3]] == belief.state[[0, 3]])  # the other dimensions at the current state
    assert "fixed at" in plot_belief(belief)._suptitle.get_text()  # type: ignore[union-attr]


def test_a_one_dimensional_env_draws_the_gain_against_the_imagined_step(tmp_path) -> None:
    model = BAEPPO("MlpPolicy", make_vec_env(Line, n_envs=1, seed=0), dynamics="svgp", seed=0, device="cpu", **TINY)
    callback = BeliefMapCallback(at=[9], dims=(0,), resolution=6, folder=tmp_path, dim_names=["x"])
    model.learn(9, callback=callback)
    (belief,) = callback.maps
    assert belief.information_gain.shape == (2, 1, 6) and np.allclose(belief.grid[0][[0, -1]], [-1, 1])
    assert np.allclose(belief.information_gain[1], _expected_gain(model, belief.grid_points(), 1), rtol=1e-5, atol=1e-7)
    assert imread(callback.paths[0]).shape[:2] == (
        round(PANEL_SIZE[1] * 100),
        round((2 * PANEL_SIZE[0] + COLORBAR_WIDTH) * 100),
    )
    assert plot_belief(belief).axes[0].get_ylabel() == "imagined step"


def test_bad_dimensions_and_ranges_name_the_argument(tmp_path, capsys) -> None:
    for dims in [(0, 0), (0, 1, 2), ()]:
        with pytest.raises(ValueError, match="dims"):
            BeliefMapCallback(dims=dims)
    with pytest.raises(ValueError, match=r"dims .* in \[0, 2\)"):
        belief_run(MOUNTAIN_CAR, "svgp", steps=6, callback=BeliefMapCallback(dims=(0, 2)), **TINY)
    callback = BeliefMapCallback(at=[6], resolution=2)
    belief_run(MOUNTAIN_CAR, "svgp", steps=6, callback=callback, **TINY)
    model, state = callback.model, callback.maps[0].state
    for kwargs, name in [
        ({"dims": (-1, 0)}, "dims"),
        ({"ranges": [(0.5, -0.5), (0.0, 1.0)]}, "ranges"),
        ({"ranges": [(0.0, 1.0)]}, "ranges"),
        ({"fixed": np.zeros(3)}, "fixed"),
        ({"action_names": ["left"]}, "action_names"),
    ]:
        with pytest.raises(ValueError, match=name):
            belief_map(model, state, **kwargs)
    with pytest.raises(ValueError, match="dim_names"):
        plot_belief(callback.maps[0], dim_names=["position"])
    with pytest.raises(SystemExit):
        main(["--env", MOUNTAIN_CAR, "--dims", "1", "1", "--out", str(tmp_path)])
    assert "dims" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--env", MOUNTAIN_CAR])  # not a Unichain, no --out: nothing to show
    assert "--out" in capsys.readouterr().err
    with pytest.raises(TypeError, match="BAEPPO"):
        PPO("MlpPolicy", make_vec_env(MOUNTAIN_CAR, n_envs=1), n_steps=8, batch_size=8).learn(8, callback=BeliefMapCallback())


def test_the_cli_refuses_picture_options_that_do_not_fit_before_the_run(tmp_path, capsys, monkeypatch) -> None:
    # Every refusal must come before any training: make training itself fail loudly.
    monkeypatch.setattr(belief_profile, "_learn", lambda *args, **kwargs: pytest.fail("the run started"))
    out = str(tmp_path)
    for extra, name in [
        (["--dims", "5"], "dims"),
        (["--dims", "0", "--dim-names", "position", "velocity"], "dim_names"),
        (["--action-names", "left", "right"], "action_names"),
        (["--dims", "0", "--fixed", "0.0", "0.0", "0.0"], "--fixed"),
        (["--steps", "60", "--at", "100"], "--at"),
    ]:
        with pytest.raises(SystemExit):
            main(["--env", MOUNTAIN_CAR, "--out", out, *extra])
        assert name in capsys.readouterr().err


def test_fixed_may_give_the_other_dimensions_only() -> None:
    np.testing.assert_allclose(belief_profile._whole_observation([0.02], [0], 2), [0.0, 0.02], rtol=1e-6)
    np.testing.assert_allclose(belief_profile._whole_observation([-0.5, 0.02], [0], 2), [-0.5, 0.02], rtol=1e-6)
    assert belief_profile._whole_observation(None, [0], 2) is None


def test_a_step_after_the_run_is_announced() -> None:
    callback = BeliefMapCallback(at=[6, 50], resolution=2)
    with pytest.warns(UserWarning, match=r"\[50\] come after the run's last step"):
        belief_run(MOUNTAIN_CAR, "svgp", steps=6, callback=callback, **TINY)
    assert [belief.step for belief in callback.maps] == [6]


def test_the_unichain_profile_command_is_the_same_command() -> None:
    assert unichain_profile.main is belief_profile.main
    assert unichain_profile.ChainProfileCallback is belief_profile.ChainProfileCallback
