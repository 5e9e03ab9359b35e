"""Your own system, end to end (docs/own_system.md): a 2-D point mass in a walled 4 x 4 m
arena with a circular obstacle, 9 discrete forces, friction mu in [0.2, 0.5] and a bounded
disturbance; its declared bounds, a hand-written and an identified LinearIntervalModel, the
SafetySpec, the sensor, the checks, and filters run on it.

    python examples/own_system.py            # every figure the chapter quotes
    python examples/own_system.py --quick    # a short run

The chapter shows these functions; tests/test_own_system.py runs a short version.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

from safe_explore import Box, LinearIntervalModel
from safe_explore.geometry import Grid
from safe_explore.perception import RangeSensor, disc_sdf, fatal_cells_of, rasterise_fatal
from safe_explore.spec import INFO_READING, SafetySpec

# --- the system and its declared bounds -----------------------------------------------
ARENA = 4.0                        # walls at x, y = 0 and 4 m (fatal on and beyond them)
OBSTACLE = (np.array([2.5, 2.5]), 0.5)   # centre (m), radius (m): a closed disc, fatal
DT = 0.1                           # control period (s)
FORCE = 1.0                        # |force| per axis (N); mass 1 kg
MU = (0.2, 0.5)                    # friction coefficient (1/s): unknown, fixed per episode
WIND = 0.1                         # disturbance |w_x|, |w_y| <= WIND (m/s^2), every step
V_MAX = 1.0                        # declared speed limit per axis (m/s): filters keep it
MARGIN = 1e-9                      # covers the plant's own float rounding
START = np.array([1.0, 1.0, 0.0, 0.0])
#: the 9 forces (N): every combination of -1, 0, +1 per axis
ACTIONS = FORCE * np.array([[fx, fy] for fx in (-1.0, 0.0, 1.0) for fy in (-1.0, 0.0, 1.0)])


def true_step(states, actions, mu, w):
    """The plant, batched: states (N, 4) = (x, y, vx, vy), action indices (N,), mu (N, 1),
    w (N, 2) -> (N, 4). v' = v + dt (u - mu v + w), p' = p + dt v'."""
    s = np.asarray(states, dtype=np.float64)
    u = ACTIONS[np.asarray(actions, dtype=np.int64)]
    v = s[:, 2:] + DT * (u - mu * s[:, 2:] + w)
    return np.concatenate([s[:, :2] + DT * v, v], axis=1)


def is_fatal(points):
    """The true fatal set on positions (N, 2) -> bool (N,): on or beyond a wall, or in the
    closed disc."""
    p = np.atleast_2d(points)
    outside = ~((p > 0.0) & (p < ARENA)).all(axis=1)
    return outside | (np.linalg.norm(p - OBSTACLE[0], axis=1) <= OBSTACLE[1])


# --- the hand-written bounding model ----------------------------------------------------
def hand_model():
    """[A], [B], [c] of the plant for every mu in MU and |w| <= WIND (the friction is an
    interval entry of A; the disturbance is the affine term c)."""
    keep = (1.0 - DT * MU[1], 1.0 - DT * MU[0])        # v' = keep * v + ...
    A_lo, A_hi = np.eye(4), np.eye(4)
    for k in (2, 3):
        A_lo[k, k], A_hi[k, k] = keep
        A_lo[k - 2, k], A_hi[k - 2, k] = DT * keep[0], DT * keep[1]
    B = np.zeros((4, 2))
    B[0, 0] = B[1, 1] = DT * DT
    B[2, 0] = B[3, 1] = DT
    c = np.array([DT * DT, DT * DT, DT, DT]) * WIND + MARGIN
    return LinearIntervalModel(A_lo, A_hi, B, B, -c, c, ACTIONS, DT)


# --- the sensor -------------------------------------------------------------------------
def make_sensor(radius=1.0, cell=0.1):
    """Range sensor over (x, y): walls from fatal_cells_of, the disc from rasterise_fatal."""
    grid = Grid.covering(Box(np.array([-0.5, -0.5]), np.array([ARENA + 0.5] * 2)), cell)
    walls = fatal_cells_of(grid, Box(np.zeros(2), np.full(2, ARENA)), None)
    disc = rasterise_fatal(grid, disc_sdf(*OBSTACLE), subdivisions=2)
    return RangeSensor(grid, walls | disc, radius, dims=(0, 1))


def brake(state):
    """An a-priori law (only the fixed-backup baseline uses it): force against the
    velocity per axis; the action index is 3 * ix + iy for forces (-1, 0, 1)[ix], [iy]."""
    ix, iy = (2 if v < -0.05 else 0 if v > 0.05 else 1 for v in state[2:])
    return 3 * ix + iy


# --- the env ----------------------------------------------------------------------------
class PointMassEnv(gym.Env):
    """2-D point mass; observation = state (x, y, vx, vy); 9 discrete forces.

    ``reset(options=...)``: ``"mu"`` fixes the friction, ``"w"`` a constant disturbance
    (2,) (the edges of the declared bounds), ``"state"`` the start state.
    """

    def __init__(self, model=None, max_steps=200):
        self.model = hand_model() if model is None else model
        self.max_steps = max_steps
        self.action_space = gym.spaces.Discrete(len(ACTIONS))
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (4,), np.float64)
        self.sensor = make_sensor()

    def safety_spec(self):
        return SafetySpec(
            model=self.model,
            state_limits=Box(np.array([-np.inf, -np.inf, -V_MAX, -V_MAX]),
                             np.array([np.inf, np.inf, V_MAX, V_MAX])),
            dt=DT, map_grid=self.sensor.grid, perceived_dims=(0, 1),
            sensor_radius=self.sensor.radius, backup_controller=brake,
            name="point-mass-arena")

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        opts = options or {}
        self.mu = float(opts.get("mu", self.np_random.uniform(*MU)))
        self.w = None if opts.get("w") is None else np.asarray(opts["w"], dtype=np.float64)
        self.s = np.array(opts.get("state", START), dtype=np.float64)
        self.t = 0
        return self.s.copy(), {INFO_READING: self.sensor.read(self.s)}

    def step(self, action):
        w = self.w if self.w is not None else self.np_random.uniform(-WIND, WIND, 2)
        self.s = true_step(self.s[None], np.array([action]), np.array([[self.mu]]),
                           w[None])[0]
        self.t += 1
        fatal = bool(is_fatal(self.s[:2])[0])
        info = {"cost": float(fatal), "fatal": fatal, INFO_READING: self.sensor.read(self.s)}
        return self.s.copy(), -float(fatal), fatal, self.t >= self.max_steps, info


# --- logged data and the identified model ------------------------------------------------
def collect_transitions(n, seed=0, mu=None, w=None, episode_len=50):
    """``n`` transitions (states (n, 4), action indices (n,), next states (n, 4)) of random
    forces, from random starts in the free arena with |v| <= V_MAX; each episode draws its
    mu (or uses ``mu``) and a fresh w per step (or the constant ``w``). Episodes end at a
    fatal state or after ``episode_len`` steps."""
    rng = np.random.default_rng(seed)
    S, A, S1 = [], [], []
    while len(S) < n:
        while True:
            s = np.concatenate([rng.uniform(0.2, ARENA - 0.2, 2), rng.uniform(-V_MAX, V_MAX, 2)])
            if not is_fatal(s[:2])[0]:
                break
        m = rng.uniform(*MU) if mu is None else mu
        for _ in range(episode_len):
            a = int(rng.integers(len(ACTIONS)))
            wk = rng.uniform(-WIND, WIND, 2) if w is None else np.asarray(w, dtype=np.float64)
            s1 = true_step(s[None], np.array([a]), np.array([[m]]), wk[None])[0]
            S.append(s)
            A.append(a)
            S1.append(s1)
            if is_fatal(s1[:2])[0] or len(S) >= n:
                break
            s = s1
    return np.array(S), np.array(A, dtype=np.int64), np.array(S1)


def edge_transitions(n_each=500, seed=1):
    """Held-out data at the extremes of the declared bounds: mu at 0.2 and 0.5, each with a
    constant disturbance at each corner of [-WIND, WIND]^2 (8 batches of ``n_each``)."""
    parts = [collect_transitions(n_each, seed + 17 * k, mu=mu, w=(sx * WIND, sy * WIND))
             for k, (mu, sx, sy) in enumerate((mu, sx, sy) for mu in MU
                                              for sx in (-1, 1) for sy in (-1, 1))]
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(3))


def identified_model(n=8000, margin=0.25, seed=None, **options):
    """Identify from ``n`` logged random transitions and validate at the extremes
    (:func:`edge_transitions`): an IdentificationResult (it warns on held-out escapes)."""
    from safe_explore.models.identification import identify_and_validate

    return identify_and_validate(collect_transitions(n, seed=n if seed is None else seed),
                                 ACTIONS, margin, dt=DT, validation=edge_transitions(),
                                 **options)


def certified_start(model):
    """Whether the certified filter (default settings) certifies START under ``model``
    after the first reading: a wide model can leave it no certified set there."""
    from safe_explore.filters import make_filter

    env = PointMassEnv(model)
    f = make_filter("certified", env.safety_spec())
    obs, info = env.reset(seed=0)
    f.reset(obs)
    f.handle_info(info)
    f.decide(obs, np.arange(len(ACTIONS)))
    return f.certified_start


# --- running filters ----------------------------------------------------------------------
def run_filter(name, model=None, episodes=5, seed=0, max_steps=200, edges=True, wind=None):
    """Random rankings through ``make_filter(name, spec)`` (default settings) and the
    wrapper; every second episode at an extreme of mu and w (``edges``); ``wind``: a
    constant disturbance (2,) in every episode instead (e.g. beyond the declared bound).
    Returns the counts and the wrapper's monitor summary."""
    from safe_explore.filters import SafetyFilterWrapper, make_filter

    base = PointMassEnv(model, max_steps=max_steps)
    t0 = time.perf_counter()
    env = SafetyFilterWrapper(base, make_filter(name, base.safety_spec(), seed=seed))
    build_s = time.perf_counter() - t0
    rng = np.random.default_rng(seed)
    fatal = stuck = steps = 0
    for ep in range(episodes):
        opts = None if wind is None else {"w": wind}
        if wind is None and edges and ep % 2 == 1:
            opts = {"mu": MU[(ep // 2) % 2], "w": rng.choice([-WIND, WIND], 2)}
        env.reset(seed=seed + ep, options=opts)
        done = False
        while not done:
            _obs, _r, term, trunc, info = env.step(rng.permutation(len(ACTIONS)))
            fatal += int(info["cost"] > 0)
            stuck += int(info["safety"]["mode"] == "stuck")
            steps += 1
            done = term or trunc
    monitor = env.monitor.summary() if env.monitor is not None else None
    return {"filter": name, "episodes": episodes, "steps": steps, "fatal": fatal,
            "stuck": stuck, "build_s": round(build_s, 1), "monitor": monitor}


def main(argv=None):
    """Print every figure docs/own_system.md quotes (``--quick``: fewer)."""
    import warnings

    from safe_explore.models import check_bounding_model
    from safe_explore.models.identification import IdentificationWarning, identify_and_validate
    from safe_explore.perception import check_sensor

    ap = argparse.ArgumentParser(description="The 'Your own system' example.")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    region = Box(np.array([0.0, 0.0, -V_MAX, -V_MAX]), np.array([ARENA, ARENA, V_MAX, V_MAX]))
    theta = Box(np.array([MU[0]]), np.array([MU[1]]))
    w = Box(np.full(2, -WIND), np.full(2, WIND))
    rep = check_bounding_model(hand_model(), true_step, region, theta, w, n_boxes=2000,
                               states_per_box=100, steps=3)
    print(f"hand-written model: {rep.n_escapes} escapes in {rep.n_samples} samples")
    sc = check_sensor(make_sensor(), is_fatal, samples_per_cell=64)
    print(f"sensor: {sc.n_missed} of {sc.n_fatal_points} sampled fatal points missed")
    seeds = (0,) if args.quick else (0, 1, 2)
    for margin in (0.1, 0.25, 0.5):
        for n in (600, 2000, 8000):
            for k in seeds:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", IdentificationWarning)
                    res = identified_model(n, margin, seed=1000 * k + n)
                rep = check_bounding_model(res.model, true_step, region, theta, w,
                                           n_boxes=2000, states_per_box=100)
                print(f"margin {margin}, {n} transitions (seed {k}): {res.n_escapes} of "
                      f"{res.n_validation} held-out escape; check_bounding_model: "
                      f"{rep.n_escapes} of {rep.n_samples}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IdentificationWarning)
        data = collect_transitions(2000, seed=2000)
        split = identify_and_validate(data, ACTIONS, 0.1, dt=DT)
    print(f"margin 0.1, 2000 transitions, a random held-out share: {split.n_escapes} of "
          f"{split.n_validation} escape")
    for n, margin in ((2000, 0.5), (8000, 0.25)):
        ok = certified_start(identified_model(n, margin).model)
        print(f"certified filter, model of {n} transitions, margin {margin}: start "
              f"certified {ok}")
    episodes = 6 if args.quick else 50
    model = identified_model().model
    zero = np.array([[0, 1], [1, 0], [0, 1], [1, 0]], dtype=bool)  # where the plant's B is 0
    spurious = max(np.abs(model.B_lo[zero]).max(), np.abs(model.B_hi[zero]).max())
    print(f"identified model (8000, 0.25): largest |[B]| entry where the plant has 0: "
          f"{spurious:.2g}")
    for name, m in (("none", None), ("fixed-backup", None), ("sherpa", None),
                    ("optisherpa", None), ("certified", None), ("sherpa", model),
                    ("certified", model)):
        out = run_filter(name, model=m, episodes=episodes)
        out["model"] = "hand-written" if m is None else "identified"
        print(out)
    print("beyond the declared wind:", run_filter("sherpa", episodes=2,
                                                   wind=np.array([3 * WIND, 0.0])))


if __name__ == "__main__":
    main()
