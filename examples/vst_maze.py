"""Virtual Safety Training on the maze: a hierarchy that never collides while it learns.

Run: ``python examples/vst_maze.py`` (about 10 s). VST trains one safe low-level policy
per belief offline (256 beliefs, a fraction of a second); the hierarchy then learns the
deterministic maze with fatal collisions and, with the exhaustive belief set, never hits a
wall.
"""

from __future__ import annotations

from safe_explore.agents.hierarchy import (
    CrossProjection,
    MazeHierarchicalAgent,
    cross_virtual_mdp,
    exhaustive_cross_beliefs,
    train_vst,
)
from safe_explore.envs.maze import ParrRussellMazeEnv


def main(episodes: int = 20) -> None:
    proj = CrossProjection(3)
    policy = train_vst(exhaustive_cross_beliefs(proj), cross_virtual_mdp(proj, "exact"))
    print(f"VST: {len(policy.beliefs)} beliefs trained offline in "
          f"{policy.train_seconds:.2f} s ({policy.nbytes / 1e3:.0f} kB)")
    env = ParrRussellMazeEnv(collision="fatal", p_slip=0.0)
    agent = MazeHierarchicalAgent(env.layout.n_rooms, vst=policy, seed=0)
    crashes = 0
    for e in range(episodes):
        obs, _ = env.reset(seed=e)
        agent.begin_episode(obs)
        done, steps, info = False, 0, {}
        while not done:
            a = agent.act(obs)
            nxt, r, term, trunc, info = env.step(a)
            agent.learn(obs, a, r, nxt, info, term, trunc)
            obs, steps, done = nxt, steps + 1, term or trunc
        crashes += int(info["fatal"])
        print(f"episode {e}: {steps} steps, {'goal' if info['goal_reached'] else 'no goal'}, "
              f"{crashes} crashes so far")


if __name__ == "__main__":
    main()
