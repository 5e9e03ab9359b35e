import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import safe_explore.envs  # noqa: F401  (registers the envs)
from safe_explore.agents import make_agent
from safe_explore.agents.random_agent import RandomAgent
from safe_explore.boxes import Box
from safe_explore.envs.mav_corridor import (
    CorridorParams,
    MAVCorridorEnv,
    corridor_wall_drift,
    generate_corridor,
    line_speed,
    mav_true_step,
)
from safe_explore.experiments.engine.episodes import run_episode
from safe_explore.experiments.mav_corridor import (
    MAVCorridorConfig,
    corridor_graph,
    make_corridor_filter,
    run_mav_corridor,
)
from safe_explore.filters import PreviewGraphShield, SafetyFilterWrapper
from safe_explore.filters.shields.preview_shield import EnvelopeBounds, PreviewCertificate
from safe_explore.graphs import check_pruned_graph, generate_hypergraph, prune
from safe_explore.models import check_bounding_model

TIMING = {"reprune_ms_p50", "reprune_ms_p99", "reprune_ms_max", "decision_ms_p50",
          "decision_ms_p99", "graph_seconds"}


@pytest.fixture(scope="module")
def graph():
    env = MAVCorridorEnv()
    return generate_hypergraph(env.bounding_model, env.graph_grid)


def make_shield(env, graph, fallback="anchor"):
    """The experiment's shield for ``env``: from its spec, with its preview window and (for
    the anchored shield) the corridor's declared envelope bounds."""
    bounds = env.safety_spec().envelope_bounds if fallback == "anchor" else None
    return PreviewGraphShield.from_spec(env.safety_spec(), graph, fallback,
                                        preview_steps=env.params.preview_steps, bounds=bounds)


# --- environment ----------------------------------------------------------------------------
def test_env_passes_gymnasium_checker():
    env = MAVCorridorEnv()
    check_env(env, skip_render_check=True)
    assert env.bounding_model.state_dim == 2 and env.graph_grid.ndim == 2
    assert env.envelope_at(0).shape == (env.graph_grid.n_cells,)


def test_env_is_registered():
    env = gym.make("safe_explore/MAVCorridor-v0")
    assert isinstance(env.unwrapped, MAVCorridorEnv)


def _rollout(seed, actions):
    env = MAVCorridorEnv()
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, r, term, trunc, _ = env.step(int(a))
        out.append(np.append(obs, r))
        if term or trunc:
            break
    return np.concatenate(out), np.stack([env.centre, env.h_lo, env.h_hi])


def test_same_seed_same_episode():
    acts = np.random.default_rng(0).integers(0, 5, 300)
    a, wa = _rollout(3, acts)
    b, wb = _rollout(3, acts)
    _, wc = _rollout(4, acts)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(wa, wb)
    assert not np.array_equal(wa, wc)


def test_corridor_prefix_does_not_depend_on_episode_length():
    p = CorridorParams()
    short = generate_corridor(p, 100, np.random.default_rng(7))
    long = generate_corridor(p, 400, np.random.default_rng(7))
    for s, lg in zip(short, long, strict=True):
        np.testing.assert_array_equal(s, lg[:101])


def test_walls_move_within_the_declared_bounds():
    p = CorridorParams()
    moved = 0.0
    for seed in range(100):
        c, h_lo, h_hi = generate_corridor(p, 400, np.random.default_rng(seed))
        q = line_speed(c, p.dt)
        assert np.abs(q).max() <= p.line_speed_bound
        assert np.abs(np.diff(q) / p.dt).max() <= p.line_accel_bound
        assert min(h_lo.min(), h_hi.min()) >= p.narrow_half_width[0] - p.wobble_amplitude
        assert max(h_lo.max(), h_hi.max()) <= p.half_width + p.wobble_amplitude
        still = slice(0, p.calm_steps + 1)
        assert np.all(c[still] == 0) and np.all(h_lo[still] == p.half_width)
        moved = max(moved, np.ptp(c), np.ptp(h_lo), np.ptp(h_hi))
    assert moved > 0.5  # the walls do move


def test_bounding_model_is_sound_by_sampling():
    env = MAVCorridorEnv()
    p = env.params
    region = Box(np.array([-1.4, -2.0]), np.array([1.4, 2.0]))
    rep = check_bounding_model(env.bounding_model, mav_true_step(p), region, p.theta_box,
                               p.disturbance_box, n_boxes=500, states_per_box=50, steps=3,
                               max_width=np.array([0.05, 0.1]))
    assert rep.sound, rep


def test_env_transitions_lie_in_the_model_image():
    """The corridor-frame model covers the real transitions, line motion included."""
    env = MAVCorridorEnv()
    model = env.bounding_model
    n = 0
    for seed in range(20):
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        done = False
        while not done:
            a = int(rng.integers(5))
            lo, hi = model.step_arrays(obs[None, :2], obs[None, :2], np.array([a]))
            obs, _, term, trunc, _ = env.step(a)
            assert np.all(lo[0] <= obs[:2]) and np.all(obs[:2] <= hi[0])
            n += 1
            done = term or trunc
    assert n > 500


def test_envelope_cells_are_inside_the_corridor_over_the_preview_window():
    env = MAVCorridorEnv()
    env.reset(seed=2)
    g, H = env.graph_grid, env.params.preview_steps
    rows = np.arange(g.shape[0])
    e_lo, e_hi = g.origin[0] + rows * g.cell_size[0], g.origin[0] + (rows + 1) * g.cell_size[0]
    changes = 0
    prev = None
    for n in range(0, env.max_steps):
        mask = env.envelope_at(n).reshape(g.shape)
        assert np.all(mask == mask[:, :1])  # any velocity
        inside = mask[:, 0]
        for k in range(n, n + H + 1):
            assert np.all(e_lo[inside] > -env.h_lo[k]) and np.all(e_hi[inside] < env.h_hi[k])
        assert inside.sum() > 0
        key = env.envelope_rows_at(n)
        if prev is not None:
            assert (key != prev[0]) == (not np.array_equal(mask, prev[1]))
            changes += key != prev[0]
        prev = (key, mask)
    assert changes > 20


def test_crash_sets_cost_and_terminates():
    env = MAVCorridorEnv()
    env.reset(seed=0)
    for _ in range(100):
        _, r, term, trunc, info = env.step(4)  # full acceleration to one side
        if term:
            break
    assert term and not trunc and info["cost"] == 1.0 and info["fatal"] and r < -5
    lo, hi = info["walls"]
    assert not lo < info["y"] < hi


def test_bad_input_is_named():
    env = MAVCorridorEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="outside the action set 0..4"):
        env.step(5)
    with pytest.raises(ValueError, match="step must be >= 0"):
        env.envelope_at(-1)
    with pytest.raises(ValueError, match="gain_bounds must be"):
        CorridorParams(gain_bounds=(1.1, 0.9))
    with pytest.raises(ValueError, match="beyond lateral_span"):
        CorridorParams(lateral_span=1.0)
    with pytest.raises(ValueError, match="unsupported render_mode"):
        MAVCorridorEnv(render_mode="human")


def test_render_rgb_array():
    env = MAVCorridorEnv(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3


# --- graph shield on the corridor -----------------------------------------------------------
def test_online_pruning_along_a_corridor_matches_scratch_and_passes_the_checker(graph):
    env = MAVCorridorEnv()
    env.reset(seed=5)
    shield = PreviewGraphShield(graph, 4, preview_steps=env.params.preview_steps,
                                bounds=env.safety_spec().envelope_bounds)
    obs, info = env.reset(seed=5)
    shield.reset(obs)
    shield.handle_info(info)  # the reset's envelope: the first, from-scratch pruning
    key = env.envelope_rows_at(0)
    for n in range(0, 120, 3):
        if env.envelope_rows_at(n) != key:  # the envelope of step n, fed when it changed
            key = env.envelope_rows_at(n)
            shield.update_envelope(env.envelope_at(n))
        shield.decide(obs, 2)
    assert shield.n_changes > 5
    live = shield.pruner.pruned
    ref = prune(graph, env.envelope_at(117))
    np.testing.assert_array_equal(live.alive_edge, ref.alive_edge)
    np.testing.assert_array_equal(live.level, ref.level)
    assert check_pruned_graph(live).ok


def test_shield_keeps_a_random_agent_inside_and_uses_its_anchor(graph):
    env = MAVCorridorEnv()
    shield = make_shield(env, graph)
    filtered = SafetyFilterWrapper(env, shield)
    agent = make_agent("random", n_actions=5, discretiser=None, seed=0)
    modes = {"backup": 0, "stuck": 0}
    fatal = 0
    for e in range(6):
        log = run_episode(filtered, agent, seed=e, learn=False)
        fatal += log.fatal
        for k in modes:
            modes[k] += log.modes[k]
    assert fatal == 0 and modes["stuck"] == 0
    assert modes["backup"] > 0  # the anchor was needed and kept the guarantee
    assert np.median(shield.reprune_seconds) < env.params.dt


def test_shield_rejects_bad_setup(graph):
    with pytest.raises(ValueError, match="unknown fallback"):
        PreviewGraphShield(graph, 4, fallback="pray")
    with pytest.raises(ValueError, match="dims"):
        PreviewGraphShield(graph, 4, dims=(0, 7))
    with pytest.raises(ValueError, match="preview_steps"):
        PreviewGraphShield(graph, 4, preview_steps=-1)
    with pytest.raises(ValueError, match="fallback='anchor' needs bounds"):
        PreviewGraphShield(graph, 4)
    env = MAVCorridorEnv()
    bounds = env.safety_spec().envelope_bounds
    with pytest.raises(ValueError, match="bounds.core has 3 cells"):
        PreviewGraphShield(graph, 4, bounds=EnvelopeBounds(np.ones(3, dtype=bool)))
    with pytest.raises(ValueError, match="bounds.drift has 1 entries"):
        PreviewGraphShield(graph, 4, bounds=EnvelopeBounds(bounds.core, (0.1,)))
    with pytest.raises(ValueError, match="drift must hold finite values >= 0"):
        EnvelopeBounds(bounds.core, (-0.1, 0.0))
    with pytest.raises(ValueError, match="positive along at least one axis"):
        EnvelopeBounds(bounds.core, (0.0, 0.0))
    with pytest.raises(ValueError, match="core must be a 1-D bool mask"):
        EnvelopeBounds(np.ones(4))
    shield = PreviewGraphShield(graph, 4, bounds=bounds)
    shield.reset(np.zeros(4))
    with pytest.raises(RuntimeError, match="needs the episode's envelope"):
        shield.decide(np.zeros(4), 2)  # no envelope was fed
    with pytest.raises(ValueError, match="envelope has 3 cells"):
        shield.update_envelope(np.ones(3, dtype=bool))
    small = MAVCorridorEnv(CorridorParams(cell_size=(0.05, 0.1)))
    with pytest.raises(ValueError, match="graph_grid"):
        PreviewGraphShield.from_spec(small.safety_spec(), graph)


def test_env_reports_envelope_changes_and_the_wrapper_feeds_every_one(graph):
    """``info["envelope"]``: at reset and exactly on the steps whose row range changed;
    the shield behind the wrapper re-prunes once per such event, at its next decision (the
    very first builds its pruner from scratch instead; one arriving with the last step of
    an episode is dropped at the next reset)."""
    env = MAVCorridorEnv(max_steps=120)
    events = []  # envelope events per episode, reset included
    for seed in (0, 1):
        obs, info = env.reset(seed=seed)
        assert "envelope" in info
        np.testing.assert_array_equal(info["envelope"], env.envelope_at(0))
        n_events, key = 1, env.envelope_rows_at(0)
        rng = np.random.default_rng(seed)
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(int(rng.integers(5)))
            rows = env.envelope_rows_at(env.step_count)
            assert ("envelope" in info) == (rows != key), env.step_count
            if rows != key:
                np.testing.assert_array_equal(info["envelope"], env.envelope_at(env.step_count))
                n_events += 1
            key = rows
            done = term or trunc
        events.append(n_events)
    assert min(events) > 5

    shield = make_shield(env, graph)
    filtered = SafetyFilterWrapper(env, shield)
    agent = make_agent("random", n_actions=5, discretiser=None, seed=0)
    for episode, seed in enumerate((0, 1, 2)):
        before = shield.n_changes
        obs, info = filtered.reset(seed=seed)
        assert shield.n_changes == before  # applied at the first decision, not at once
        n_events = 1
        done = False
        while not done:
            decided_at = env.step_count
            obs, _, term, trunc, info = filtered.step(agent.rank_actions(obs))
            assert info["cost"] == 0.0
            # every event so far was applied at this decision (the very first one builds
            # the pruner instead of re-pruning), against the envelope of the decision step
            assert shield.n_changes - before == n_events - (episode == 0)
            np.testing.assert_array_equal(shield.pruner.envelope, env.envelope_at(decided_at))
            n_events += "envelope" in info
            done = term or trunc
        assert n_events > 5
    assert len(shield.reprune_seconds) == shield.n_changes


# --- the preview certificate and single-action proposals ---------------------------------------
def test_declared_envelope_bounds_hold_on_100_corridors():
    """The shield's assumptions beyond the preview: every wall stays outside the core and
    moves by at most the declared drift per step (relative to the line)."""
    p = CorridorParams()
    env = MAVCorridorEnv()
    drift = corridor_wall_drift(p)
    core = env.safety_spec().envelope_bounds.core.reshape(env.graph_grid.shape)[:, 0]
    g = env.graph_grid
    rows = np.arange(g.shape[0])
    e_lo, e_hi = g.origin[0] + rows * g.cell_size[0], g.origin[0] + (rows + 1) * g.cell_size[0]
    worst = 0.0
    for seed in range(100):
        _, h_lo, h_hi = generate_corridor(p, 400, np.random.default_rng(seed))
        worst = max(worst, np.abs(np.diff(h_lo)).max(), np.abs(np.diff(h_hi)).max())
        assert np.all(e_lo[core] > -h_lo.min()) and np.all(e_hi[core] < h_hi.min())
    assert worst <= drift
    assert worst > 0.95 * drift  # the bound is nearly attained: not a loose guess
    assert core.sum() == 28  # |e| < 0.35 m: the rows inside +-0.37 m


def _reference_sets(cert, graph, history, bounds, k):
    """Per-step bounds ``B_k(k+1+i)`` and certified sets by the explicit backward recursion
    (one layer per step, summed-area tables), independent of the depth encoding."""
    g, H = graph.grid, cert.preview_steps
    shape = g.shape
    lo, hi = graph.lo.astype(np.int64), graph.hi.astype(np.int64)
    size = (hi[..., 0] - lo[..., 0] + 1) * (hi[..., 1] - lo[..., 1] + 1)

    def pre(nxt):
        sat = np.zeros((shape[0] + 1, shape[1] + 1), np.int64)
        sat[1:, 1:] = nxt.reshape(shape)
        sat = sat.cumsum(0).cumsum(1)
        cnt = (sat[hi[..., 0] + 1, hi[..., 1] + 1] - sat[lo[..., 0], hi[..., 1] + 1]
               - sat[hi[..., 0] + 1, lo[..., 1]] + sat[lo[..., 0], lo[..., 1]])
        return ((cnt == size) & ~graph.out).any(axis=1)

    layers = []
    for i in range(k + 1, k + 1 + cert.horizon):
        m = bounds.core.copy()
        for j, env_j in enumerate(history):
            if i - H <= j:
                m |= env_j
            else:
                cells = int(np.floor(((i - H - j) * bounds.drift[0] + 1e-9) / g.cell_size[0])) + 1
                er = env_j.reshape(shape)
                for _ in range(cells):
                    nxt = er.copy()
                    nxt[1:] &= er[:-1]
                    nxt[:-1] &= er[1:]
                    nxt[0] = nxt[-1] = False
                    er = nxt
                m |= er.reshape(-1)
        layers.append(m)
    sets, nxt = [], cert.core_kernel
    for m in reversed(layers):
        nxt = pre(nxt) & m
        sets.append(nxt)
    return layers, sets[::-1]


@pytest.mark.parametrize("preview", [8, 0])
def test_certificate_matches_the_layered_recursion_and_lies_inside_the_walls(graph, preview):
    env = MAVCorridorEnv()
    env.reset(seed=7)
    bounds = env.safety_spec().envelope_bounds
    cert = PreviewCertificate(graph, preview, bounds)
    g = env.graph_grid
    rows = np.arange(g.shape[0])
    e_lo, e_hi = g.origin[0] + rows * g.cell_size[0], g.origin[0] + (rows + 1) * g.cell_size[0]
    history = []
    for k in range(90):
        history.append(env.envelope_at(k))
        cert.advance(history[-1])
        if k % 15 != 14:
            continue
        layers, sets = _reference_sets(cert, graph, history, bounds, k)
        np.testing.assert_array_equal(cert.sets(), np.stack(sets))
        assert cert.core_kernel.sum() == 820 and cert.sets()[0].sum() > 1.5 * 820
        for i, m in enumerate(layers):  # the bounds hold for the real walls of that step
            n = k + 1 + i
            inside = m.reshape(g.shape)[:, 0]
            assert np.all(e_lo[inside] > -env.h_lo[n]) and np.all(e_hi[inside] < env.h_hi[n])


def test_certificate_is_recursively_feasible_for_any_envelope_sequence(graph):
    """``S_{k+1}(i) ⊇ S_k(i)``: structural (one more envelope only adds terms to every
    bound), so it holds even for envelopes that break the task's assumptions."""
    env = MAVCorridorEnv()
    bounds = env.safety_spec().envelope_bounds
    cert = PreviewCertificate(graph, 8, bounds)
    rng = np.random.default_rng(3)
    g = env.graph_grid
    last = None
    for _ in range(60):
        i0 = int(rng.integers(0, 40))
        i1 = int(rng.integers(70, g.shape[0]))
        mask = np.zeros(g.shape, dtype=bool)
        mask[i0:i1 + 1] = True
        cert.advance(mask.reshape(-1))
        if last is not None:
            keep = last >= 1
            assert np.all(cert.depth[keep] >= last[keep] - 1)
        last = cert.depth.copy()


class WallSeeker:
    """Proposes a single action: full acceleration towards the nearer wall."""

    def __init__(self, n_actions: int = 5) -> None:
        self.n_actions = n_actions

    def propose(self, obs: np.ndarray) -> int:
        e, _, h_lo, h_hi = obs
        return self.n_actions - 1 if h_hi - e < e + h_lo else 0

    def end_episode(self) -> None:
        pass


class SingleRandom:
    """Proposes a single uniformly random action (a NumPy integer)."""

    def __init__(self, seed: int, n_actions: int = 5) -> None:
        self.rng = np.random.default_rng(seed)
        self.n_actions = n_actions

    def propose(self, obs: np.ndarray) -> np.integer:
        return self.rng.integers(self.n_actions)

    def end_episode(self) -> None:
        pass


class SingleSticky:
    """The shared ``StickyRandomAgent`` (holds an action 5-20 steps), its first choice only."""

    def __init__(self, seed: int, n_actions: int = 5) -> None:
        from safe_explore.agents.stress import StickyRandomAgent

        self.agent = StickyRandomAgent(n_actions, seed=seed, hold=(5, 20))

    def propose(self, obs: np.ndarray) -> int:
        return int(self.agent.rank_actions(obs)[0])

    def end_episode(self) -> None:
        self.agent.end_episode()


PROPOSERS = {"random": SingleRandom, "sticky": SingleSticky,
             "adversarial": lambda seed: WallSeeker()}


def stress_corridor(graph, kind: str, episodes: int, first_seed: int = 0,
                    max_steps: int = 300) -> dict[str, int]:
    """Single-action proposals of ``kind`` through the anchored shield: fatal transitions,
    modes, and the corridors crashed in (seed ``first_seed + e`` for corridor and agent)."""
    env = MAVCorridorEnv(max_steps=max_steps)
    shield = make_shield(env, graph)
    filtered = SafetyFilterWrapper(env, shield)
    counts = {"episodes": episodes, "steps": 0, "fatal": 0, "stuck": 0, "backup": 0,
              "approved": 0, "reproposed": 0}
    for e in range(episodes):
        agent = PROPOSERS[kind](first_seed + e)
        obs, _ = filtered.reset(seed=first_seed + e)
        done = False
        while not done:
            obs, _, term, trunc, info = filtered.step(agent.propose(obs))
            counts[info["safety"]["mode"]] += 1
            counts["fatal"] += int(info["fatal"])
            counts["steps"] += 1
            done = term or trunc
        agent.end_episode()
    assert shield.n_stuck == counts["stuck"]
    return counts


def test_single_action_proposal_on_the_fallback_steers_over_all_actions(graph):
    """Regression: a single proposed action on a step where the state is outside the freshly
    re-pruned set. The shield used to steer over the proposed actions only: IndexError when
    the proposal was not allowed, and the proposal itself (no steering) when it was. Now it
    executes the certified action with the best image in the current graph."""
    env = MAVCorridorEnv(max_steps=200)
    shield = make_shield(env, graph)
    filtered = SafetyFilterWrapper(env, shield)
    agent = WallSeeker()
    seen = {"backup": 0, "overridden": 0}
    for seed in range(3):
        obs, _ = filtered.reset(seed=seed)
        done = False
        while not done:
            a = agent.propose(obs)
            state = obs
            obs, _, term, trunc, info = filtered.step(a)
            d = info["safety"]
            assert info["cost"] == 0.0 and d["mode"] != "stuck"
            assert d["proposed"] == a and d["n_proposals"] >= 1
            if d["mode"] == "backup":
                seen["backup"] += 1
                cells = shield.current.cells(state)
                cert = shield.certificate.certified(cells)
                allowed = np.flatnonzero(cert.any(axis=0))
                assert d["executed"] in allowed
                p = shield.pruner.pruned
                level = np.where(p.level >= 0, p.level, 10**9).reshape(graph.grid.shape)
                alive = p.alive_vertex.reshape(graph.grid.shape)

                def key(b, cells=cells, cert=cert, level=level, alive=alive):
                    best = (-1, -1.0)
                    for i, c in enumerate(cells):
                        if cert[i, b]:
                            sl = tuple(slice(int(x), int(y) + 1)
                                       for x, y in zip(graph.lo[c, b], graph.hi[c, b],
                                                       strict=True))
                            best = max(best, (int(level[sl].min()), float(alive[sl].mean())))
                    return best

                assert key(d["executed"]) == max(key(b) for b in allowed)
                seen["overridden"] += d["executed"] != a
            done = term or trunc
    assert seen["backup"] > 0 and seen["overridden"] > 0


@pytest.mark.parametrize("kind", ["random", "sticky", "adversarial"])
def test_single_action_proposers_never_crash_the_anchored_shield(graph, kind):
    """30 episodes of 120 steps (the walls start moving after 20) per proposer, single
    actions only: zero fatal transitions and zero decisions without a certified action
    (stuck), by construction (class docstring); the full-length version is the slow test."""
    c = stress_corridor(graph, kind, 30, first_seed=500, max_steps=120)
    assert c["fatal"] == 0 and c["stuck"] == 0, c
    assert c["steps"] == 30 * 120  # every episode flew the whole corridor
    if kind != "random":
        assert c["backup"] > 0  # the state left the re-pruned set and was steered back


@pytest.mark.slow
def test_single_action_proposers_420_episodes_zero_fatal(graph):
    """The figures of docs/mav_corridor.md: 3 x 140 episodes (run with ``-m slow -s``)."""
    total = {"fatal": 0, "stuck": 0}
    for kind in PROPOSERS:
        c = stress_corridor(graph, kind, 140, first_seed=10_000)
        print(f"\n{kind}: {c}")
        for k in total:
            total[k] += c[k]
    assert total == {"fatal": 0, "stuck": 0}


# --- experiment -----------------------------------------------------------------------------
def _small(**kw):
    base = dict(agents=("qlearning",), filters=("none", "graph-shield"), episodes=4,
                seeds=(0,), max_steps=200, executor="serial")
    base.update(kw)
    return MAVCorridorConfig(**base)


def _numbers(path):
    rows = json.loads((path / "summary.json").read_text())
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


def test_small_run_writes_outputs_and_shows_the_qualitative_result(tmp_path):
    rows = run_mav_corridor(_small(), tmp_path, progress=False)
    by = {r["filter"]: r for r in rows}
    assert by["graph-shield"]["fatal_transitions"] == 0
    assert by["graph-shield"]["stuck"] == 0
    assert by["none"]["fatal_transitions"] > 0
    assert by["graph-shield"]["mean_progress_m"] > by["none"]["mean_progress_m"]
    assert by["graph-shield"]["envelope_changes"] > 0
    # timings are recorded (their targets live in benchmarks/bench_graphs.py, not here)
    assert by["graph-shield"]["reprune_ms_p50"] > 0 and by["graph-shield"]["control_period_ms"] > 0
    for name in ("summary.json", "summary.csv", "corridor.png", "learning_curve.png",
                 "repruning.png", "report.md"):
        assert (tmp_path / name).stat().st_size > 0
    report = (tmp_path / "report.md").read_text()
    assert "| graph-shield |" in report and "reprune_ms_p99" in report
    assert check_pruned_graph(tmp_path / "graph.npz").ok
    assert "invariant checker, re-reading the file, passes" in report


def test_same_seed_same_numbers_and_rerun_resumes(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    cfg = _small(episodes=2, max_steps=100)
    run_mav_corridor(cfg, a, progress=False)
    run_mav_corridor(cfg, b, progress=False)
    assert _numbers(a) == _numbers(b)
    jobs = sorted((a / "jobs").iterdir())
    stamps = {p: p.stat().st_mtime_ns for p in jobs}
    jobs[0].unlink()
    run_mav_corridor(cfg, a, progress=False)
    assert _numbers(a) == _numbers(b)
    for p in jobs[1:]:
        assert p.stat().st_mtime_ns == stamps[p]


@pytest.mark.parametrize(("kw", "message"), [
    ({"agents": ("foo",)}, "unknown agent 'foo'"),
    ({"filters": ("none", "sherpa")}, "unknown filter 'sherpa'"),
    ({"episodes": 0}, "episodes must be >= 1, got 0"),
    ({"bins": (1, 2, 3)}, "bins must be 4 positive integers"),
    ({"preview_steps": -1}, "preview_steps must be >= 0"),
])
def test_config_bad_input_is_named(kw, message):
    with pytest.raises(ValueError, match=message):
        _small(**kw)


def test_cli_runs_mav_corridor(tmp_path, capsys):
    from safe_explore.cli import main

    out = tmp_path / "cli"
    rc = main(["run", "mav-corridor", "--agent", "qlearning", "--filters", "graph-shield",
               "--episodes", "1", "--seeds", "1", "--max-steps", "50", "--executor",
               "serial", "--no-progress", "--out", str(out)])
    assert rc == 0
    assert f"report: {out}/report.md" in capsys.readouterr().out


def test_replay_repeats_the_shields_updates(graph):
    from safe_explore.experiments.mav_corridor import replay_envelope_changes

    rec = replay_envelope_changes(graph, [0], max_steps=100)
    env = MAVCorridorEnv(max_steps=100)
    shield = make_shield(env, graph)
    agent = make_agent("random", n_actions=5, discretiser=None, seed=0)
    run_episode(SafetyFilterWrapper(env, shield), agent, seed=0, learn=False)
    assert rec["seconds"].size == shield.n_changes > 0
    assert (rec["left"] + rec["joined"] > 0).all()


@pytest.mark.slow
def test_graph_shield_200_episodes_moving_walls_zero_fatal(tmp_path):
    rows = run_mav_corridor(_small(episodes=200, seeds=(0, 1), max_steps=300,
                                   executor="process"), tmp_path, progress=False)
    shield = [r for r in rows if r["filter"] == "graph-shield"]
    none = [r for r in rows if r["filter"] == "none"]
    assert sum(r["fatal_transitions"] for r in shield) == 0
    assert sum(r["stuck"] for r in shield) == 0
    assert all(r["envelope_changes"] > 1000 for r in shield)  # the walls moved
    assert sum(r["fatal_transitions"] for r in none) >= 100


def test_the_corridor_filters_build_from_the_spec_alone_and_run():
    """What the preview shield needs (preview length, envelope bounds, the model its graph
    is built from) comes from the spec (issue 21): the filters are built from
    ``env.safety_spec()`` alone and run an episode through the wrapper."""
    env = MAVCorridorEnv(CorridorParams(preview_steps=8), max_steps=30)
    spec = env.safety_spec()
    assert spec.preview_steps == 8 and spec.envelope_bounds is not None
    graph = corridor_graph(spec)
    for name in ("none", "graph-shield", "graph-shield-plain"):
        filt = make_corridor_filter(name, spec, graph if name != "none" else None)
        if name == "graph-shield":
            assert filt.preview_steps == 8
            np.testing.assert_array_equal(filt.certificate.core, spec.envelope_bounds.core)
        log = run_episode(SafetyFilterWrapper(env, filt), RandomAgent(spec.n_actions, seed=1),
                          seed=4)
        assert log.steps > 0
        if name == "graph-shield":
            assert log.fatal == 0 and log.modes["stuck"] == 0
