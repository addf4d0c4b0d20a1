"""A learned extrinsic reward model ``r = f_psi(s, a)`` for imagined transitions (section 3.2)."""

import torch as th
from torch import nn

from sb3_bae.dynamics.base import DynamicsModel

__all__ = ["RewardModel"]


class RewardModel(nn.Module):
    """
    MLP regression of real extrinsic rewards on the dynamics model's normalised inputs ``[s, enc(a)]``.

    :param input_dim: size of the dynamics model's inputs
    :param hidden_sizes: hidden layer widths
    :param learning_rate: Adam learning rate
    """

    def __init__(self, input_dim: int, hidden_sizes: tuple[int, ...] = (64, 64), learning_rate: float = 1e-3) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        last = input_dim
        for width in hidden_sizes:
            layers += [nn.Linear(last, width), nn.ReLU()]
            last = width
        layers.append(nn.Linear(last, 1))
        self.net = nn.Sequential(*layers)
        self.optimizer = th.optim.Adam(self.parameters(), lr=learning_rate)

    def forward(self, normalized_inputs: th.Tensor) -> th.Tensor:
        return self.net(normalized_inputs).squeeze(-1)

    def fit(self, normalized_inputs: th.Tensor, rewards: th.Tensor, n_steps: int, batch_size: int = 256) -> float:
        """
        Mean-squared-error steps on minibatches of the real transitions.

        :param normalized_inputs: ``(n, input_dim)``
        :param rewards: ``(n,)``
        :param n_steps: gradient steps
        :param batch_size: minibatch size
        :return: mean loss
        """
        losses = []
        n = normalized_inputs.shape[0]
        for _ in range(n_steps):
            index = th.randint(n, (min(batch_size, n),), device=normalized_inputs.device)
            loss = nn.functional.mse_loss(self(normalized_inputs[index]), rewards[index])
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            losses.append(loss.item())
        return float(sum(losses) / max(len(losses), 1))

    def reward_fn(self, dynamics: DynamicsModel):
        """A ``reward_fn(obs, action, next_obs)`` for imagination, using ``dynamics``' input encoding."""

        def predict_reward(obs: th.Tensor, actions: th.Tensor, next_obs: th.Tensor) -> th.Tensor:
            with th.no_grad():
                return self(dynamics.encode(obs, actions))

        return predict_reward
