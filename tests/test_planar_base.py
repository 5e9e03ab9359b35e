"""The two planar envs (``Quadrotor2D-v0``, ``ClutteredMAV-v0``) share one base
(:mod:`safe_explore.envs.planar_base`); their trajectories are pinned by digests recorded
before the base existed, so the refactor (and any later one) keeps observations, rewards,
terminations and ``info`` bit for bit."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from safe_explore.envs.cluttered_mav import ClutteredMAVEnv
from safe_explore.envs.quadrotor2d import Quadrotor2DEnv
from safe_explore.envs.scenarios import ClutteredMAVScenario, QuadrotorScenario

N_STEPS = 150


def _make(kind: str):
    if kind == "quadrotor":
        return Quadrotor2DEnv(max_steps=60)
    if kind == "quadrotor-sparse":
        return Quadrotor2DEnv(max_steps=60, reward="sparse")
    if kind == "quadrotor-continuous":
        return Quadrotor2DEnv(max_steps=60, continuous=True)
    return ClutteredMAVEnv(max_steps=60)


def _options(kind: str, episode: int):
    """Every third episode through a scenario (fixed θ and wind, or the MAV's layout
    seed), to pin the scenario path of ``reset`` as well."""
    if episode % 3 != 1:
        return None
    if kind.startswith("quadrotor"):
        return {"scenario": QuadrotorScenario(theta=(0.98, 0.3), wind=(0.15, -0.15))}
    return {"scenario": ClutteredMAVScenario(layout_seed=episode, theta=(1.2, 0.05),
                                             wind=(-0.3, 0.3))}


def trajectory_digest(kind: str, seed: int) -> str:
    """SHA-256 over ``N_STEPS`` steps of random actions (seeded), resetting on episode
    end: obstacles, observations, rewards, flags and every ``info`` entry (the sensor
    reading's block and mask included)."""
    env = _make(kind)
    rng = np.random.default_rng(seed)
    h = hashlib.sha256()

    def feed_info(info):
        for key in sorted(info):
            v = info[key]
            h.update(key.encode())
            if key == "sensor_reading":
                for a in (v.i0, v.i1, v.fatal):
                    h.update(np.ascontiguousarray(a).tobytes())
            else:
                h.update(np.ascontiguousarray(np.asarray(v, dtype=np.float64)).tobytes())

    episode = 0
    obs, info = env.reset(seed=seed, options=_options(kind, episode))
    h.update(obs.tobytes())
    h.update(env.obstacles.lo.tobytes() + env.obstacles.hi.tobytes())
    feed_info(info)
    for _ in range(N_STEPS):
        if kind == "quadrotor-continuous":
            action = rng.uniform(-1.0, 1.0, size=2)
        else:
            action = int(rng.integers(env.action_space.n))
        obs, reward, term, trunc, info = env.step(action)
        h.update(obs.tobytes())
        h.update(np.float64(reward).tobytes())
        h.update(bytes([term, trunc]))
        feed_info(info)
        if term or trunc:
            episode += 1
            obs, info = env.reset(seed=seed + 1000 * episode, options=_options(kind, episode))
            h.update(obs.tobytes())
            h.update(env.obstacles.lo.tobytes() + env.obstacles.hi.tobytes())
            feed_info(info)
    return h.hexdigest()


#: recorded with the envs as they were before the planar base (commit 2f22936)
RECORDED: dict[tuple[str, int], str] = {
    ('quadrotor', 0): '41b8bf3aae327cceb04faf5cd505d98951f529285726a150917c6b3e78c262dd',
    ('quadrotor', 1): 'c27f872b33b9bc8ccada3c13edfa862e9868bede067f558a0ba3e8e1b61eb5d7',
    ('quadrotor', 2): '8cbc1a26c9b3b6a612dc7fc985e05f0e0acd2991620b74ef463067c2300dc8fc',
    ('quadrotor-sparse', 0): '4ed1908f97263ee5b87e70b050b8d23c574a9666b1fb27ab421e608f5411718d',
    ('quadrotor-sparse', 1): '650a04fbea41a9f210014e2516af07daea12b4148c6f4a3e1ace50b1241b74dc',
    ('quadrotor-sparse', 2): '4ab05dff2b39cd79cb1b7901fa0ef042a32c8c8ea752b12e0e65d657495edc63',
    ('quadrotor-continuous', 0): '664b257493ea6b62854949b6f706fbccc0f418f269dc6e68929dd3892cac60f8',
    ('quadrotor-continuous', 1): 'ea0b55660a8d935927be97712b14ea1f4d4693a756ae6cf480d8efd949ca20e5',
    ('quadrotor-continuous', 2): '070ba2ccb6bd863b554864611ae3cc9ffa99b3129b6285f0e4f06208553a370e',
    ('cluttered-mav', 0): '7a781a6bb1a795bab1972ff95cb34f06dc96ec5114e1d5f1063397a43b0c1eb7',
    ('cluttered-mav', 1): '09ee65e7e7ab5821f0ee5d1c40a95b65d3ba2fddbccdd5ca47363b4c4cb017ff',
    ('cluttered-mav', 2): '937c5b167ad2f6d5ad04f41b6b2679f0578254482563275029e3a095dd1a0ab6',
}


def model_digest(kind: str) -> str:
    """SHA-256 of the spec's bounding model (interval matrices, action table), the state
    limits and the map grid."""
    spec = _make(kind).safety_spec()
    m = spec.model
    h = hashlib.sha256()
    for a in (m.A_lo, m.A_hi, m.B_lo, m.B_hi, m.c_lo, m.c_hi, m.actions, spec.state_limits.lo,
              spec.state_limits.hi, spec.map_grid.origin, spec.map_grid.cell_size,
              np.asarray(spec.map_grid.shape), spec.sensor_radius):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()


#: recorded as :data:`RECORDED`
RECORDED_MODELS: dict[str, str] = {
    'quadrotor': 'f55a344c7bb24917d009785e82fb2ddcfbd26dcc138252f0ed2e04b5aa7f3fe2',
    'quadrotor-continuous': 'e58b259f487fe89f13715a545e042bc8470847c0aaa009a414551d3caad83015',
    'cluttered-mav': '19cace974d029a2316cb94142531e08ec6ecf67230742cf6d4a9984f7dc8c269',
}


@pytest.mark.parametrize("kind", sorted(RECORDED_MODELS))
def test_models_unchanged(kind):
    assert model_digest(kind) == RECORDED_MODELS[kind]


@pytest.mark.parametrize(("kind", "seed"), sorted(RECORDED))
def test_trajectories_unchanged(kind, seed):
    assert trajectory_digest(kind, seed) == RECORDED[(kind, seed)]


def test_the_digest_sees_a_changed_action():
    """The digest is not blind: one different action changes it."""
    assert trajectory_digest("quadrotor", 0) != trajectory_digest("quadrotor", 1)


if __name__ == "__main__":  # prints the table (to record it)
    for k in ("quadrotor", "quadrotor-sparse", "quadrotor-continuous", "cluttered-mav"):
        for s in range(3):
            print(f"    ({k!r}, {s}): {trajectory_digest(k, s)!r},")
    for k in ("quadrotor", "quadrotor-continuous", "cluttered-mav"):
        print(f"    {k!r}: {model_digest(k)!r},")
