"""The flocking env with every reward turned to NaN after `nan_after` steps: a bad number injected into a training
run, for the tests (`--env-id nan_reward_env`, with tests/ on the Python path)."""

import flocking_env


class NanRewardEnv:
    def __init__(self, env, nan_after):
        self.env, self.nan_after, self.steps = env, nan_after, 0

    def __getattr__(self, name):
        return getattr(self.env, name)

    def reset(self, *args, **kwargs):
        return self.env.reset(*args, **kwargs)

    def step(self, actions):
        observations, rewards, terminations, truncations, infos = self.env.step(actions)
        self.steps += 1
        if self.steps > self.nan_after:
            rewards = {agent: float("nan") for agent in rewards}
        return observations, rewards, terminations, truncations, infos


def parallel_env(nan_after=100, **kwargs):
    return NanRewardEnv(flocking_env.parallel_env(**kwargs), nan_after)
