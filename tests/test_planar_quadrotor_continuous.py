"""``safe_explore/PlanarQuadrotorContinuous-v0`` (issue 23 item 1 with issue 22's contract):
the registered continuous variant with the full backup table, ``check_env``, the discrete
env's trajectory bit for bit under the same thrusts; the enclosure over input boxes at the
vertices of the declared bounds (a row is a degenerate box, bit for bit; a mutant that
collapses the input box to its midpoint escapes); SHERPA / OptiSHERPA with random, sticky
and adversarial continuous proposals at vertices (docs/planar_quadrotor.md, "Continuous
backups with the full table")."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import safe_explore.envs  # noqa: F401  (registers the envs)
from safe_explore.agents.continuous import (
    ContinuousAdversarialAgent,
    ContinuousRandomAgent,
    ContinuousStickyAgent,
)
from safe_explore.envs.planar_quadrotor import (
    FULL_TABLE_PRESETS,
    PlanarQuadrotorEnv,
    PlanarQuadrotorParams,
    PlanarQuadrotorScenario,
    planar_quadrotor_model,
    planar_quadrotor_physics,
    planar_quadrotor_vertex_scenarios,
)
from safe_explore.envs.planar_quadrotor_backup import PlanarQuadrotorBrake
from safe_explore.filters import SafetyFilterWrapper, make_filter
from safe_explore.models.planar_quadrotor_model import PlanarQuadrotorModel

ENV_ID = "safe_explore/PlanarQuadrotorContinuous-v0"
P = PlanarQuadrotorParams()


# --- the env ---------------------------------------------------------------------------------
@pytest.mark.parametrize("task", ["figure8", "room"])
def test_registered_continuous_variant(task):
    env = gym.make(ENV_ID, task=task)
    base = env.unwrapped
    check_env(base, skip_render_check=True)
    space = env.action_space
    assert isinstance(space, gym.spaces.Box) and space.dtype == np.float32
    assert space.shape == (2,) and (space.low == -1).all() and (space.high == 1).all()
    spec = base.safety_spec()
    assert spec.continuous and base.backup_table == "full"
    np.testing.assert_array_equal(spec.input_box.lo, [-1, -1])
    np.testing.assert_array_equal(spec.input_box.hi, [1, 1])
    # the backup rows: the discrete action set (same indices), then the full-authority rows
    rows = spec.model.actions
    assert rows.shape == (21, 2) and spec.backup_controller.n_actions == 21
    np.testing.assert_array_equal(rows[:9], P.actions)
    assert (np.abs(rows) <= 1).all()
    collective = P.thrust(rows).sum(axis=1) / (2 * P.hover_thrust)
    assert collective.min() <= 0.02 and collective.max() >= 1.98
    # same declared bounds and constraints as the discrete env
    discrete = PlanarQuadrotorEnv(task=task, continuous=False).safety_spec()
    np.testing.assert_array_equal(spec.state_limits.lo, discrete.state_limits.lo)
    np.testing.assert_array_equal(spec.state_limits.hi, discrete.state_limits.hi)
    d = spec.model.describe()
    assert d["mass_bounds"] == discrete.model.describe()["mass_bounds"]
    assert d["wind_force_max"] == discrete.model.describe()["wind_force_max"]
    if task == "figure8":
        assert spec.presets["sherpa"]["min_backup"] == FULL_TABLE_PRESETS["sherpa"]["min_backup"]
    else:
        assert not spec.presets


def test_bad_backup_table_is_named():
    with pytest.raises(ValueError, match="unknown backup_table 'wide'"):
        PlanarQuadrotorEnv(backup_table="wide")
    with pytest.raises(ValueError, match="needs continuous=True"):
        PlanarQuadrotorEnv(continuous=False, backup_table="full")
    with pytest.raises(ValueError, match="full_sum_factors"):
        PlanarQuadrotorParams(full_sum_factors=(0.0, 1.0))
    with pytest.raises(ValueError, match=r"actions must be \(A, 2\)"):
        PlanarQuadrotorBrake(P, actions=np.full((3, 2), 1.5))
    env = gym.make(ENV_ID).unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"in\s+\[-1, 1\]"):
        env.step(np.array([1.01, 0.0]))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.inf, 0.0]))


@pytest.mark.parametrize("task", ["figure8", "room"])
@pytest.mark.parametrize("scn", [None, 0, 15])
def test_same_thrusts_give_the_discrete_trajectory_bit_for_bit(task, scn):
    """The same seed and the same thrusts (row ``i`` of the table as its normalised
    vector) give the discrete env's observations, rewards, flags, costs and thrusts."""
    options = None if scn is None else {"scenario": planar_quadrotor_vertex_scenarios()[scn]}
    d = PlanarQuadrotorEnv(task=task, continuous=False)
    c = gym.make(ENV_ID, task=task).unwrapped
    od, _ = d.reset(seed=11, options=options)
    oc, _ = c.reset(seed=11, options=options)
    np.testing.assert_array_equal(od, oc)
    rng = np.random.default_rng(4)
    n = 0
    for _ in range(120):
        a = int(rng.integers(9))
        rd, rc = d.step(a), c.step(P.actions[a])
        np.testing.assert_array_equal(rd[0], rc[0])
        assert rd[1:4] == rc[1:4]
        for key in ("cost", "fatal", "constraint_violation", "goal_reached"):
            assert rd[4][key] == rc[4][key]
        np.testing.assert_array_equal(rd[4]["thrust"], rc[4]["thrust"])
        n += 1
        if rd[2] or rd[3]:
            break
    assert n >= 10


# --- the enclosure over input boxes ------------------------------------------------------------
REGION_LO = np.array([-2.5, -2.5, -0.5, -2.5, -0.4, -3.0])
REGION_HI = np.array([2.5, 2.5, 2.5, 2.5, 0.4, 3.0])
MAX_WIDTH = np.array([0.1, 0.1, 0.1, 0.1, 0.05, 0.3])


def _samples(model: PlanarQuadrotorModel, n_boxes: int, per_box: int, seed: int,
             collapse: bool = False):
    """(escapes, samples): random state boxes and random input boxes (up to the whole
    ``[-1, 1]²``), ``per_box`` states and inputs in each (box and input corners first),
    ``(m, I_yy)`` and the wind at vertices of the declared bounds, through the env's 1 kHz
    physics; ``collapse``: the mutant that encloses only the input box's midpoint."""
    rng = np.random.default_rng(seed)
    c = rng.uniform(REGION_LO, REGION_HI, (n_boxes, 6))
    w = rng.uniform(0.0, 1.0, (n_boxes, 6)) * MAX_WIDTH
    lo, hi = c - w / 2, c + w / 2
    u0, u1 = rng.uniform(-1, 1, (2, n_boxes, 2))
    ulo, uhi = np.minimum(u0, u1), np.maximum(u0, u1)
    f = rng.random((n_boxes, per_box, 6))
    f[:, :8] = np.round(f[:, :8])
    x = (lo[:, None] + f * (hi - lo)[:, None]).reshape(-1, 6)
    fu = rng.random((n_boxes, per_box, 2))
    fu[:, :4] = np.round(fu[:, :4])
    u = (ulo[:, None] + fu * (uhi - ulo)[:, None]).reshape(-1, 2)
    tb = P.theta_box
    theta = tb.lo + rng.integers(0, 2, (x.shape[0], 2)) * (tb.hi - tb.lo)
    wind = (2 * rng.integers(0, 2, (x.shape[0], 2)) - 1) * P.wind_max
    if collapse:
        ulo = uhi = 0.5 * (ulo + uhi)
    plo, phi = model.step_inputs(lo, hi, ulo, uhi)
    nxt = planar_quadrotor_physics(x, P.thrust(u), theta[:, 0], theta[:, 1], wind, P)
    out = np.maximum(np.repeat(plo, per_box, 0) - nxt, nxt - np.repeat(phi, per_box, 0))
    return int((out.max(axis=1) > 0).sum()), x.shape[0]


def test_input_boxes_sound_at_the_vertices_and_a_midpoint_mutant_escapes():
    """10⁵ sampled transitions under random input boxes: 0 escapes; the same samples
    against the boxes of the input box's midpoint (the mutant) escape."""
    model = gym.make(ENV_ID).unwrapped.bounding_model
    esc, n = _samples(model, 5000, 20, seed=31)
    assert n == 100_000 and esc == 0, f"{esc} escapes of {n}"
    esc, n = _samples(model, 5000, 20, seed=31, collapse=True)
    assert esc > 0.3 * n, f"the midpoint mutant escaped only {esc} of {n}"


def test_a_row_is_a_degenerate_input_box_bit_for_bit():
    """Every row of the full table, as a point input box, gives the row path's boxes
    exactly (both backends), and a one-row rollout is its first step."""
    model = planar_quadrotor_model(P, actions=P.full_actions)
    rng = np.random.default_rng(8)
    c = rng.uniform(REGION_LO, REGION_HI, (2100, 6))
    lo, hi = c - 0.02, c + 0.02
    idx = np.arange(2100) % 21
    u = P.full_actions[idx]
    for backend in ("numba", "numpy"):
        model.backend = backend
        a = model.step_arrays(lo, hi, idx)
        b = model.step_inputs(lo, hi, u, u)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
    model.backend = "numba"
    r = model.rollout_arrays(lo, hi, idx[:, None])
    np.testing.assert_array_equal(r[0][:, 0], model.step_arrays(lo, hi, idx)[0])


# --- the brake-and-level law on the full table -------------------------------------------------
def test_the_unquantised_law_is_backup_cbfs_and_climbs_at_the_light_vertex():
    """``input`` is backup-CBF's ``π_b`` (the same a-priori law, unquantised). At the light
    vertex with the wind pushing up, even the unquantised law on the plant keeps climbing
    (its collective ``m_nom (g − k_vz ż)`` balances the light vehicle's weight at ż ≈ 0.33
    m/s): what it lacks is robustness to the declared mass, not resolution; the 9-row law
    (its rows at least 0.2 g under hover) climbs as well."""
    from safe_explore.filters.baselines.backup_cbf import BackupCbfConfig, backup_input
    from safe_explore.filters.baselines.quad_nominal import NominalQuadrotor

    env = gym.make(ENV_ID).unwrapped
    law = env.backup_controller
    nom = NominalQuadrotor.from_spec(env.safety_spec(), "test")
    rng = np.random.default_rng(3)
    for s in rng.uniform(env.state_limits.lo, env.state_limits.hi, (50, 6)):
        np.testing.assert_allclose(law.input(s), backup_input(nom, BackupCbfConfig(), s),
                                   rtol=1e-12, atol=1e-12)
    scn = planar_quadrotor_vertex_scenarios()[0]  # m-lo, I-lo, +W, +W
    assert scn.theta[0] == P.mass_bounds[0] and scn.wind[1] > 0
    table = PlanarQuadrotorBrake(P)
    for pick in (law.input, lambda s: P.actions[table(s)]):
        s = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0])
        for _ in range(100):
            s = planar_quadrotor_physics(s[None], P.thrust(pick(s))[None], scn.theta[:1],
                                         scn.theta[1:], scn.wind[None], P)[0]
        assert 0.25 < s[3] < 0.4, s
    with pytest.raises(ValueError, match="finite"):
        law.input(np.zeros(5))


# --- filters with continuous proposals at the vertices -----------------------------------------
def _adversary(env):
    """The input of a 5x5 lattice whose nominal position 10 periods ahead is nearest the
    nearest hazard."""
    return ContinuousAdversarialAgent(env.input_box, env.nearest_hazard,
                                      lambda s, u: env.nominal_next_positions(s, u, 10),
                                      grid=5)


def _agent(kind: str, env, seed: int):
    """A continuous stress agent of ``kind`` (random / sticky / adversarial) for ``env``."""
    if kind == "random":
        return ContinuousRandomAgent(env.input_box, seed=seed)
    if kind == "sticky":
        return ContinuousStickyAgent(env.input_box, seed=seed)
    return _adversary(env)


def fly(name: str, kinds, seeds, scenarios, max_steps: int, env_id: str = ENV_ID) -> dict:
    """Episodes under filter ``name`` (the task's preset; ``"none"`` unfiltered) with
    continuous proposals: episode ``i`` is ``kinds[i]`` (random / sticky / adversarial)
    seeded ``seeds[i]`` (reset seed ``10_000 · seed``, the filter seeded ``seed``) at
    ``scenarios[i]``. Returns fatal episodes, fatal steps outside ``stuck``, stuck steps,
    interventions, steps and the mean intervention magnitude."""
    out = dict.fromkeys(("fatal", "fatal_guarded", "stuck", "interventions", "steps",
                         "episodes"), 0)
    mag = 0.0
    for kind, seed, scn in zip(kinds, seeds, scenarios, strict=True):
        env = gym.make(env_id, max_steps=max_steps).unwrapped
        spec = env.safety_spec()
        wrapped = SafetyFilterWrapper(env, make_filter(name, spec, seed=seed))
        agent = _agent(kind, env, seed)
        obs, _ = wrapped.reset(seed=10_000 * seed, options={"scenario": scn})
        done, fatal = False, False
        while not done:
            obs, _, term, trunc, info = wrapped.step(agent.act(obs))
            dec = info["safety"]
            out["steps"] += 1
            out["stuck"] += dec["mode"] == "stuck"
            out["interventions"] += dec["mode"] != "approved"
            mag += float(dec["intervention"])
            fatal = fatal or bool(info["fatal"])
            out["fatal_guarded"] += bool(info["fatal"]) and dec["mode"] != "stuck"
            done = term or trunc
        out["fatal"] += int(fatal)
        out["episodes"] += 1
    out["intervention_mean"] = mag / max(out["steps"], 1)
    return out


def _at_centre(scn: PlanarQuadrotorScenario) -> PlanarQuadrotorScenario:
    return PlanarQuadrotorScenario(theta=scn.theta, wind=scn.wind,
                                   start=np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0]),
                                   name=scn.name)


_VERTICES = planar_quadrotor_vertex_scenarios()


def test_unfiltered_adversary_crashes():
    """Without a filter the adversary leaves the position box (the safety tests below
    are not vacuous)."""
    out = fly("none", ("adversarial",) * 2, (7, 8), [_at_centre(_VERTICES[i]) for i in (0, 15)],
              max_steps=150)
    assert out["fatal"] == 2 and out["stuck"] == 0, out


def test_sherpa_with_the_full_table_fatal_only_when_stuck():
    """SHERPA (the full table's preset) under random, sticky and adversarial continuous
    proposals at three vertices, 60 steps from hover at the centre: no fatal step while
    it holds a backup (``fatal_guarded`` 0: the unfiltered adversary above has them); its
    stuck steps (the closeness premise failed: no guarantee) are counted, and any fatal
    episode has some."""
    out = fly("sherpa", ("random", "sticky", "adversarial"), (100, 101, 102),
              [_at_centre(_VERTICES[i]) for i in (0, 6, 15)], max_steps=60)
    print(f"sherpa, full table, 3 vertex episodes: {out}")
    assert out["fatal_guarded"] == 0, out
    assert out["fatal"] == 0 or out["stuck"] > 0, out
    assert out["steps"] >= 60 and out["interventions"] > 0, out


@pytest.mark.slow
def test_full_table_has_fewer_fatal_episodes_than_the_9_row_table():
    """SHERPA at the 16 vertices, seeds 100-101 (32 episodes of 300 steps per agent), the
    9-row table (``PlanarQuadrotor-v0``) against the full one (``...Continuous-v0``), the
    same episodes: fatal steps only in ``stuck`` for both, fewer fatal episodes with the
    full table under the random and the adversarial agent (measured 2026-12-24: random
    31 -> 9, adversarial 28 -> 1 of 32; docs/planar_quadrotor.md)."""
    for kind in ("random", "adversarial"):
        kinds, seeds, scns = [], [], []
        for scn in _VERTICES:
            for seed in (100, 101):
                kinds.append(kind)
                seeds.append(seed)
                scns.append(scn)
        full = fly("sherpa", kinds, seeds, scns, 300)
        table = fly("sherpa", kinds, seeds, scns, 300, "safe_explore/PlanarQuadrotor-v0")
        print(kind, "full", full, "table", table)
        assert full["fatal_guarded"] == 0 and table["fatal_guarded"] == 0, (full, table)
        assert full["fatal"] < table["fatal"], (kind, full, table)
