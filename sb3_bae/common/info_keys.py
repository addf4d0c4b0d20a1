"""Names of the ``info`` entries that the wrappers, BAEPPO and the metrics callback share.

One place for each key, so that a producer and its readers cannot drift apart.
"""

__all__ = ["EXTRINSIC_REWARD", "INTRINSIC_REWARD", "IS_SUCCESS", "TERMINAL_OBSERVATION", "TIME_LIMIT_TRUNCATED"]

#: the environment's own reward, kept by an intrinsic-reward wrapper that replaces ``reward`` with a bonus
EXTRINSIC_REWARD = "extrinsic_reward"
#: the exploration bonus an intrinsic-reward wrapper added
INTRINSIC_REWARD = "intrinsic_reward"
#: whether the goal was reached (gymnasium-robotics' and our environments' convention)
IS_SUCCESS = "is_success"
#: SB3 VecEnvs: the last observation of an episode, before the automatic reset
TERMINAL_OBSERVATION = "terminal_observation"
#: SB3 VecEnvs: whether an episode ended by its time limit
TIME_LIMIT_TRUNCATED = "TimeLimit.truncated"
