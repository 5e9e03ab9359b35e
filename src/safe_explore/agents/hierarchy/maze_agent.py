"""Hierarchical and flat learners for the Parr–Russell maze (docs/methods.md §8).

**Hierarchy** (:class:`MazeHierarchicalAgent`). Options ``o_d`` = "go to the next room in
direction ``d``" (N, E, S, W). The high level learns ``Q(room, d)`` by SMDP Q-learning and
picks an option whenever none runs, among the directions the agent's map does not prove
closed (:meth:`MazeMap.side_closed`). An option ends when the agent enters another room
(success when it is the neighbour in ``d``), after ``option_cap`` steps, when the map
proves side ``d`` closed, or with the episode. The low level is one Q table over the
:class:`~safe_explore.agents.hierarchy.projection.CrossProjection` (the sensed distances in
the option's frame) and the four relative actions, shared by every option and room, with
the pseudo-reward +1 per cell advanced along ``d``, −1 per cell back, ``lateral_reward``
otherwise, ``success_reward`` on reaching the neighbour room and ``crash_reward`` on a
collision.

**With VST** (``vst`` given): the low-level table starts from the policies VST learned
offline for each belief, and the low level only ever executes actions that the matched
belief's policy marks safe. A reading no belief matches exactly (a non-exhaustive set), or
whose belief has no safe action, goes to the fallback:

* ``"conservative"`` (default): the safe actions of the least pessimistic belief that calls
  fatal every cell the reading does not show free (sound: such an action avoids a superset
  of the real fatal cells); if it has none, step back to the previous cell (safe with
  deterministic dynamics: the agent came from there), or, on an episode's first step, a
  move into a cell the reading shows free;
* ``"nearest"``: the safe actions of the belief with the fewest disagreeing cells (not
  sound; it measures what exhaustiveness buys).

**Flat** (:class:`FlatMazeAgent`): tabular Q-learning over the cells, the baseline.
"""

from __future__ import annotations

import numpy as np

from safe_explore.agents.hierarchy.beliefs import MATCH_RULES
from safe_explore.agents.hierarchy.mapping import MazeMap
from safe_explore.agents.hierarchy.projection import REL_MOVES, CrossProjection, check_observation
from safe_explore.agents.hierarchy.smdp import SMDPQLearner
from safe_explore.agents.hierarchy.vst import EXIT, VirtualMDP, VSTPolicy

#: projected bounding models of the maze's one-step motion in an option frame
MAZE_MODELS = ("exact", "slip")
_DR = (-1, 0, 1, 0)
_DC = (0, 1, 0, -1)


def cross_virtual_mdp(projection: CrossProjection, model: str = "exact",
                      lateral_reward: float = -0.2) -> VirtualMDP:
    """The virtual space of a cross projection under a projected model of the motion.

    ``model="exact"``: a move goes where it is aimed (the deterministic maze);
    ``"slip"``: it may also slip 90° to either side (worst case over the stochastic maze).
    Rewards are the low level's pseudo-rewards of the displacement reached.
    """
    if model not in MAZE_MODELS:
        raise ValueError(f"unknown projected maze model {model!r}; choose one of: "
                         f"{', '.join(MAZE_MODELS)}")
    n = projection.n_cells
    k_max = 1 if model == "exact" else 3
    succ = np.full((n, 4, k_max), -1, dtype=np.int64)
    rew = np.zeros((n, 4, k_max))
    for c in range(n):
        a0, r0 = projection.cell_offsets[c]
        for k in range(4):
            moves = [k] if model == "exact" else [k, (k + 1) % 4, (k + 3) % 4]
            for j, m in enumerate(moves):
                da, dr = REL_MOVES[m]
                target = projection.cell_at(a0 + da, r0 + dr)
                succ[c, k, j] = EXIT if target < 0 else target
                rew[c, k, j] = 1.0 if da > 0 else -1.0 if da < 0 else lateral_reward
    return VirtualMDP(succ, rew, np.arange(n), n, name=f"maze cross ({model} model)")


class MazeHierarchicalAgent:
    """Options + SMDP Q-learning over rooms + a projected low level (see module docstring).

    Args:
        n_rooms: the maze's rooms ``(rows, cols)`` (its structure is known, not its walls).
        room_size: cells per room side; sensor_range: the range sensor's range (cells).
        vst: the policies of Virtual Safety Training (None: a low level learned from zero
            with no safety restriction); fallback: see the module docstring.
        seed: seeds the agent's own generator.
    """

    def __init__(self, n_rooms: tuple[int, int], room_size: int = 12, sensor_range: int = 3,
                 vst: VSTPolicy | None = None, fallback: str = "conservative",
                 seed: int | None = None, alpha_high: float = 0.2, gamma_high: float = 0.99,
                 epsilon_high: float = 0.1, alpha_low: float = 0.2, gamma_low: float = 0.9,
                 epsilon_low: float = 0.1, option_cap: int = 100, success_reward: float = 5.0,
                 crash_reward: float = -10.0, lateral_reward: float = -0.2) -> None:
        if fallback not in MATCH_RULES:
            raise ValueError(f"unknown fallback {fallback!r}; choose one of: "
                             f"{', '.join(MATCH_RULES)}")
        if int(option_cap) < 1:
            raise ValueError(f"option_cap must be >= 1, got {option_cap!r}")
        if not 0.0 <= float(epsilon_low) <= 1.0 or not 0.0 < float(alpha_low) <= 1.0:
            raise ValueError("epsilon_low must lie in [0, 1] and alpha_low in (0, 1]")
        self.projection = proj = CrossProjection(sensor_range)
        self.map = MazeMap(n_rooms, room_size, sensor_range)
        self.room_size = int(room_size)
        self.n_cols = self.map.n_rooms[1]
        self.high = SMDPQLearner(self.map.n_rooms[0] * self.map.n_rooms[1], 4, alpha_high,
                                 gamma_high, epsilon_high, seed=seed)
        self.rng = np.random.default_rng(None if seed is None else seed + 7_919)
        self.alpha_low, self.gamma_low = float(alpha_low), float(gamma_low)
        self.epsilon_low = float(epsilon_low)
        self.option_cap = int(option_cap)
        self.success_reward, self.crash_reward = float(success_reward), float(crash_reward)
        self.lateral_reward = float(lateral_reward)
        self.vst = vst
        self.fallback = fallback
        self.q_low = np.zeros((proj.n_states, 4))
        #: per projected state: relative actions the low level may take (all without VST)
        self.allowed = np.ones((proj.n_states, 4), dtype=bool)
        #: per projected state: 0 matched a belief, 1 fallback belief, 2 step-back fallback
        self.source = np.zeros(proj.n_states, dtype=np.int8)
        if vst is not None:
            self._apply_vst(vst)
        self.option: int | None = None
        self.counts = {"options": 0, "fallback_steps": 0, "step_back": 0}
        self._last_move: int | None = None

    def _apply_vst(self, vst: VSTPolicy) -> None:
        proj = self.projection
        vst.beliefs.check_fits(proj.n_cells, "the maze's cross projection")
        if vst.mdp.n_states != proj.n_cells:
            raise ValueError("the VST policy was trained on another virtual space than the "
                             "maze's cross projection")
        for p in range(proj.n_states):
            mask = proj.masks[p]
            b = vst.beliefs.match(mask)
            src = 0
            if b < 0 or not vst.safe[b, 0].any():
                b = vst.beliefs.match_rule(mask, self.fallback)
                src = 1
            if b >= 0 and vst.safe[b, 0].any():
                self.q_low[p] = vst.q[b, 0]
                self.allowed[p] = vst.safe[b, 0]
                self.source[p] = src
            else:
                self.allowed[p] = False
                self.source[p] = 2

    # --- helpers ----------------------------------------------------------------------
    def _room(self, obs) -> tuple[int, int]:
        return int(obs[0]) // self.room_size, int(obs[1]) // self.room_size

    def _room_id(self, room: tuple[int, int]) -> int:
        return room[0] * self.n_cols + room[1]

    def _available(self, room: tuple[int, int]) -> np.ndarray:
        return np.array([not self.map.side_closed(room, d) for d in range(4)])

    def _proj(self, obs, d: int) -> int:
        return self.projection.index_fast(int(obs[2]), int(obs[3]), int(obs[4]), int(obs[5]),
                                          d)

    def _pick_low(self, p: int) -> int | None:
        allowed = np.flatnonzero(self.allowed[p])
        if allowed.size == 0:
            return None
        if self.rng.random() < self.epsilon_low:
            return int(allowed[self.rng.integers(allowed.size)])
        vals = self.q_low[p, allowed]
        best = allowed[vals == vals.max()]
        return int(best[self.rng.integers(best.size)])

    # --- the interface the experiment drives ----------------------------------------
    def _obs(self, obs) -> np.ndarray:
        x = check_observation(obs, 6, "MazeHierarchicalAgent")
        rows, cols = self.map.shape
        if not (0 <= x[0] < rows and 0 <= x[1] < cols) or (x[2:] < 0).any() \
                or (x[2:] > self.projection.sensor_range).any():
            raise ValueError(f"MazeHierarchicalAgent: observation {x.tolist()} is not a cell "
                             f"of the {rows} x {cols} maze with distances in "
                             f"0..{self.projection.sensor_range}")
        return x

    def begin_episode(self, obs) -> None:
        """Start an episode at ``obs`` (the map persists across episodes: same maze)."""
        obs = self._obs(obs)
        self.map.update(obs)
        self.option = None
        self._last_move = None

    def act(self, obs) -> int:
        """The world action (0..3 = N, E, S, W) to execute at ``obs``."""
        obs = self._obs(obs)
        if self.option is None:
            room = self._room(obs)
            avail = self._available(room)
            self.option = self.high.choose(self._room_id(room), avail)
            self._opt_room, self._opt_steps = room, 0
            self._opt_ret, self._opt_disc = 0.0, 1.0
            self.counts["options"] += 1
        d = self.option
        p = self._proj(obs, d)
        self._p = p
        rel = self._pick_low(p)
        if self.source[p]:
            self.counts["fallback_steps"] += 1
        if rel is None:
            self.counts["step_back"] += 1
            if self._last_move is not None:
                world = (self._last_move + 2) % 4
            else:  # no previous cell: a move the reading shows free, best by the low level
                free = np.array([obs[2 + (d + k) % 4] >= 1 for k in range(4)])
                vals = np.where(free, self.q_low[p], -np.inf) if free.any() else self.q_low[p]
                world = (d + int(np.argmax(vals))) % 4
            self._rel = (world - d) % 4
            return world
        self._rel = rel
        return (d + rel) % 4

    def learn(self, obs, action: int, reward: float, next_obs, info: dict, terminated: bool,
              truncated: bool) -> None:
        """Learn from the executed transition (low level every step, high level at the end
        of an option)."""
        d = self.option
        if d is None:
            raise RuntimeError("learn() needs a preceding act()")
        obs, next_obs = self._obs(obs), self._obs(next_obs)
        self.map.update(next_obs)
        fatal = bool(info.get("fatal", False))
        dr, dc = int(next_obs[0]) - int(obs[0]), int(next_obs[1]) - int(obs[1])
        if dr or dc:
            self._last_move = next(k for k in range(4) if (_DR[k], _DC[k]) == (dr, dc))
        ahead = dr * _DR[d] + dc * _DC[d]
        r_low = 1.0 if ahead > 0 else -1.0 if ahead < 0 else self.lateral_reward
        self._opt_steps += 1
        self._opt_ret += self._opt_disc * float(reward)
        self._opt_disc *= self.high.gamma
        room = self._room(next_obs)
        ended = terminated or truncated
        entered = room != self._opt_room
        target_room = (self._opt_room[0] + _DR[d], self._opt_room[1] + _DC[d])
        if fatal:
            r_low += self.crash_reward
        elif entered and room == target_room:
            r_low += self.success_reward
        option_done = (ended or entered or self._opt_steps >= self.option_cap
                       or self.map.side_closed(self._opt_room, d))
        p, a = self._p, self._rel
        if option_done:
            target = r_low
        else:
            p2 = self._proj(next_obs, d)
            allowed = self.allowed[p2]
            row = self.q_low[p2, allowed] if allowed.any() else self.q_low[p2]
            target = r_low + self.gamma_low * float(row.max())
        self.q_low[p, a] += self.alpha_low * (target - self.q_low[p, a])
        if option_done:
            nxt = self._room_id(room)
            self.high.update(self._room_id(self._opt_room), d, self._opt_ret, self._opt_steps,
                             nxt, None if terminated else self._available(room), terminated)
            self.option = None

    def end_episode(self) -> None:
        """Nothing to decay (ε stays fixed)."""

    def greedy_route(self, start_room: tuple[int, int] = (0, 0), max_rooms: int = 64
                     ) -> list[tuple[int, int]]:
        """Rooms visited by following the greedy high-level policy from ``start_room``
        through the intended neighbours (stops on a revisit, at the map's edge or after
        ``max_rooms``)."""
        route = [start_room]
        room = start_room
        n_r, n_c = self.map.n_rooms
        while len(route) < max_rooms:
            d = self.high.greedy(self._room_id(room), self._available(room))
            nxt = (room[0] + _DR[d], room[1] + _DC[d])
            if not (0 <= nxt[0] < n_r and 0 <= nxt[1] < n_c) or nxt in route:
                break
            route.append(nxt)
            room = nxt
            if room == (n_r - 1, n_c - 1):
                break
        return route


class FlatMazeAgent:
    """Flat tabular Q-learning over the maze's cells: ``Q(cell, action)``, ε-greedy with
    ties broken at random, the baseline of the hierarchy (no map, no options)."""

    def __init__(self, shape: tuple[int, int], seed: int | None = None, alpha: float = 0.2,
                 gamma: float = 0.99, epsilon: float = 0.1) -> None:
        rows, cols = (int(v) for v in shape)
        if rows < 1 or cols < 1:
            raise ValueError(f"bad maze shape {shape!r}")
        if not 0.0 < float(alpha) <= 1.0 or not 0.0 <= float(gamma) <= 1.0 \
                or not 0.0 <= float(epsilon) <= 1.0:
            raise ValueError("need 0 < alpha <= 1, 0 <= gamma <= 1, 0 <= epsilon <= 1")
        self.cols = cols
        self.q = np.zeros((rows * cols, 4))
        self.alpha, self.gamma, self.epsilon = float(alpha), float(gamma), float(epsilon)
        self.rng = np.random.default_rng(seed)
        self.counts: dict[str, int] = {}

    def _s(self, obs) -> int:
        return int(obs[0]) * self.cols + int(obs[1])

    def begin_episode(self, obs) -> None:
        """Nothing to do (a flat learner has no option state)."""

    def act(self, obs) -> int:
        """ε-greedy action (0–3) in the cell of ``obs``, ties broken at random."""
        if self.rng.random() < self.epsilon:
            return int(self.rng.integers(4))
        row = self.q[self._s(obs)]
        best = np.flatnonzero(row == row.max())
        return int(best[self.rng.integers(best.size)])

    def learn(self, obs, action: int, reward: float, next_obs, info: dict, terminated: bool,
              truncated: bool) -> None:
        """One Q-learning update of ``Q(cell, action)`` (no bootstrap when ``terminated``)."""
        s, s2 = self._s(obs), self._s(next_obs)
        target = float(reward) if terminated else float(reward) + self.gamma * self.q[s2].max()
        self.q[s, action] += self.alpha * (target - self.q[s, action])

    def end_episode(self) -> None:
        """ε stays fixed."""
