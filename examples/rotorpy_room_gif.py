"""Write a GIF of one SHERPA-filtered episode of ``safe_explore/RotorpyRoom-v0``.

    python examples/rotorpy_room_gif.py [--seed 100] [--steps 120] [--agent adversarial]
                                        [--out rotorpy_room.gif]

Needs the ``[rotorpy]`` extra (``pip install 'safe-explore[rotorpy]'``). The frames are
``RotorpyRoomEnv.render()`` (top and side views, the path flown); the GIF is written with
Pillow, which matplotlib already depends on. Prints the episode's outcome.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from PIL import Image

from safe_explore.envs.rotorpy_room import RotorpyRoomEnv
from safe_explore.experiments.rotorpy_room import AGENTS, make_agent
from safe_explore.filters import SafetyFilterWrapper, make_filter


def write_gif(out: Path, seed: int = 100, steps: int = 120, agent: str = "adversarial",
              every: int = 2) -> dict:
    """Fly one episode (reset seed ``seed``, at most ``steps`` control periods) under
    SHERPA with ``agent``, render every ``every``-th step, write the GIF to ``out``;
    returns ``{"steps", "fatal", "goal", "stuck", "interventions", "frames"}``."""
    env = RotorpyRoomEnv(max_steps=steps, render_mode="rgb_array")
    wrapped = SafetyFilterWrapper(env, make_filter("sherpa", env.safety_spec(), seed=0))
    act = make_agent(agent, env, seed)
    obs, _ = wrapped.reset(seed=seed)
    frames = [env.render()]
    stuck = interventions = t = 0
    done = False
    info: dict = {}
    while not done:
        obs, _, term, trunc, info = wrapped.step(act.rank_actions(obs))
        t += 1
        stuck += info["safety"]["mode"] == "stuck"
        interventions += info["safety"]["mode"] != "approved"
        done = term or trunc
        if t % every == 0 or done:
            frames.append(env.render())
    images = [Image.fromarray(f) for f in frames]
    images[0].save(out, save_all=True, append_images=images[1:],
                   duration=int(1000 * env.params.dt * every), loop=0)
    return {"steps": t, "fatal": bool(info["fatal"]), "goal": bool(info["goal_reached"]),
            "stuck": stuck, "interventions": interventions, "frames": len(frames)}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--steps", type=int, default=120)
    ap.add_argument("--agent", choices=AGENTS, default="adversarial")
    ap.add_argument("--out", type=Path, default=Path("rotorpy_room.gif"))
    a = ap.parse_args(argv)
    res = write_gif(a.out, a.seed, a.steps, a.agent)
    print(f"{a.out}: {res}")


if __name__ == "__main__":
    main()
