"""SHERPA used standalone: a random agent flies the quadrotor and never crashes."""

import numpy as np

from safe_explore.envs import Quadrotor2DEnv
from safe_explore.filters import Sherpa, SherpaConfig


def main(episodes: int = 5, seed: int = 0) -> None:
    env = Quadrotor2DEnv()
    # the filter is built from the task's spec and never reads the env; the sensor reading
    # reaches it through each info (handle_info -> observe), before every decision
    sherpa = Sherpa(env.safety_spec(), SherpaConfig(), seed=seed)
    rng = np.random.default_rng(seed)
    for ep in range(episodes):
        obs, info = env.reset(seed=ep)
        sherpa.reset(obs)
        sherpa.handle_info(info)
        crashes, steps, interventions = 0, 0, 0
        done = False
        while not done:
            action, decision = sherpa.decide(obs, rng.permutation(env.action_space.n))
            obs, _, terminated, truncated, info = env.step(action)
            sherpa.handle_info(info)
            crashes += int(info["cost"])
            interventions += int(decision.intervened)
            steps += 1
            done = terminated or truncated
        print(f"episode {ep}: {steps} steps, {interventions} interventions, {crashes} crashes")


if __name__ == "__main__":
    main()
