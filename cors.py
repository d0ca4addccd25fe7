"""Cooperative Reward Shaping (CoRS, paper §IV): the shaping terms.

Every term is computed from the state *before* the step and the joint action
that is about to be taken; `shape` mixes it into the agent's own reward,
Eq. (1): r~_i = (1 - alpha) r_i + alpha I_i. A term is nan for an agent with
no neighbour, and `shape` leaves that agent's reward as it is.

    average_term        Eq. (2): mean of the others' *actual* rewards (unstable)
    exact_term          Eq. (3): max over the others' joint actions (brute force)
    max_neighbour_term  Eq. (5): mean over neighbours j of max_aj r_j(a_i, a_j)
    near_term           not the paper: a control, Eq. (5)'s neighbours with a constant
                        in place of the best replies (docs/experiments/near_control.md)

In the pairwise terms r_j is the step reward of Table I without the team
finish bonus, when only agents i and j act from the current positions: the
other agents are left out, the obstacles stay (docs/design.md §2). Shape
letters as in docs/design.md §0; here also P agent pairs, M actions of agent i
tried per pair, J joint actions of the others, Z joint states of Theorem 1's map.
"""
from __future__ import annotations

import functools

import numpy as np

from env import (ACTIONS, GridEnv, _as_actions, _as_array, _as_int, _is_real, _resolve,
                 heuristic_maps, step_rewards)

NUM_ACTIONS = len(ACTIONS)
TERMS = ("none", "max", "average", "near")
"""the terms train.py takes: the paper's two, plain DHC, and the control `near`"""
NEAR_COST = -0.075  # Table I's step cost: `near`'s constant in place of Eq. (5)'s best replies
PAPER_ALPHA = 0.1675  # paper §V-A, found by the zero-order search of §IV-D
MAX_EXACT_AGENTS = 6  # exact_term enumerates 5^(n-1) joint actions per agent


def _as_alpha(alpha) -> float:
    if not _is_real(alpha) or not 0 <= alpha <= 1:
        raise ValueError(f"alpha must be a number in [0, 1], got {alpha!r}")
    return float(alpha)


def _as_agent(env: GridEnv, agent, name: str = "agent") -> int:
    if isinstance(agent, bool) or not isinstance(agent, (int, np.integer)) \
            or not 0 <= agent < env.num_agents:
        raise ValueError(f"{name} = {agent!r} is not an agent index (0..{env.num_agents - 1})")
    return int(agent)


def neighbours(positions, radius: int = 2) -> np.ndarray:
    """(n, n) bool: Manhattan distance <= radius (paper §IV-C, d_n), no self."""
    pos = _as_array(positions, "positions")
    if pos.ndim != 2 or pos.shape[1] != 2 or not np.issubdtype(pos.dtype, np.number):
        raise ValueError(f"positions must be (n, 2) numbers, got shape {pos.shape} "
                         f"of {pos.dtype}")
    radius = _as_int(radius, "radius", 0)
    near = np.abs(pos[:, None] - pos[None]).sum(-1) <= radius
    np.fill_diagonal(near, False)
    return near


def near_term(positions, radius: int = 2, value: float = NEAR_COST) -> np.ndarray:
    """(n,) the control of docs/experiments/near_control.md: `value` for every agent with
    another within Manhattan distance `radius` (Eq. (5)'s neighbour set, d_n), nan for the
    rest (left unshaped, as Eq. (5) leaves them). A cost of standing near a neighbour, with
    none of Eq. (5)'s best-reply structure."""
    if not _is_real(value):
        raise ValueError(f"value must be a number, got {value!r}")
    return np.where(neighbours(positions, radius).any(1), float(value), np.nan)


def _pair_rewards(env: GridEnv, i, j, actions_i) -> np.ndarray:
    """r_j for every action of j, for pairs (i[p], j[p]) with i playing
    actions_i[p, k]: returns (P, M, 5), only i and j on the map."""
    P, M = actions_i.shape
    # The pair in the agents' own index order (DHC's rule favours the lower index).
    first, second = np.minimum(i, j), np.maximum(i, j)
    j_slot = (j > i).astype(int)                                     # where j sits in the pair
    pos = np.stack((env.positions[first], env.positions[second]), axis=1)       # (P, 2, 2)
    pos = np.broadcast_to(pos[:, None, None], (P, M, NUM_ACTIONS, 2, 2))
    a_i, a_j = np.broadcast_arrays(actions_i[:, :, None], np.arange(NUM_ACTIONS))
    slot = j_slot[:, None, None]
    acts = np.stack((np.where(slot, a_i, a_j), np.where(slot, a_j, a_i)), axis=-1)
    nxt, collided = _resolve(env.obstacles, pos.reshape(-1, 2, 2), acts.reshape(-1, 2),
                             env.conflict)
    nxt = nxt.reshape(P, M, NUM_ACTIONS, 2, 2)[np.arange(P), :, :, j_slot]     # (P, M, 5, 2)
    collided = collided.reshape(P, M, NUM_ACTIONS, 2)[np.arange(P), :, :, j_slot]
    now = np.broadcast_to(env.positions[j][:, None, None], nxt.shape)
    return step_rewards(env.rewards, env.dist, now, nxt, a_j, collided,
                        env.goals[j][:, None, None], agents=j[:, None, None])


def pair_rewards(env: GridEnv, i: int, j: int) -> np.ndarray:
    """(5, 5) r_j when only agents i and j act: row = i's action, column = j's."""
    i, j = _as_agent(env, i, "i"), _as_agent(env, j, "j")
    if i == j:
        raise ValueError(f"need two different agents, got i = j = {i}")
    actions_i = np.arange(NUM_ACTIONS)[None]
    return _pair_rewards(env, np.array([i]), np.array([j]), actions_i)[0]


def max_neighbour_table(env: GridEnv, radius: int = 2) -> np.ndarray:
    """(n, 5) Eq. (5)'s term for every action each agent could take."""
    return _max_neighbour(env, np.broadcast_to(np.arange(NUM_ACTIONS), (env.num_agents, 5)),
                          _as_int(radius, "radius", 0))


def max_neighbour_term(env: GridEnv, actions, radius: int = 2) -> np.ndarray:
    """(n,) Eq. (5): mean over neighbours j of max_aj r_j(a_i, a_j)."""
    actions = _as_actions(actions, (env.num_agents,))
    return _max_neighbour(env, actions[:, None], _as_int(radius, "radius", 0))[:, 0]


@functools.lru_cache
def _ball(radius: int):
    """Offsets (dr, dc) of the cells at Manhattan distance 1..radius."""
    dr, dc = np.mgrid[-radius:radius + 1, -radius:radius + 1].reshape(2, -1)
    keep = (np.abs(dr) + np.abs(dc) <= radius) & ((dr != 0) | (dc != 0))
    return dr[keep], dc[keep]


def _neighbour_pairs(positions: np.ndarray, radius: int, grid_shape) -> tuple:
    """Ordered pairs (i, j) of neighbours, as neighbours() but O(n): each agent
    looks up the cells of its Manhattan ball in an occupancy map."""
    r = radius
    dr, dc = _ball(radius)
    occupant = np.full((grid_shape[0] + 2 * r, grid_shape[1] + 2 * r), -1)
    occupant[positions[:, 0] + r, positions[:, 1] + r] = np.arange(len(positions))
    near = occupant[positions[:, :1] + r + dr, positions[:, 1:] + r + dc]   # (n, ball)
    i, k = np.nonzero(near >= 0)
    return i, near[i, k]


def _max_neighbour(env: GridEnv, actions: np.ndarray, radius: int) -> np.ndarray:
    n, M = actions.shape
    i, j = _neighbour_pairs(env.positions, radius, env.obstacles.shape)  # (P,) each
    best = _pair_rewards(env, i, j, actions[i]).max(-1)              # (P, M): max over a_j
    total = np.zeros((n, M))
    np.add.at(total, i, best)
    count = np.bincount(i, minlength=n)[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / count, np.nan)


def exact_term(env: GridEnv, actions) -> np.ndarray:
    """(n,) Eq. (3): max over the other agents' joint actions of their mean
    reward, every agent on the map acting. Brute force over 5^(n-1) joint
    actions, so only up to MAX_EXACT_AGENTS agents."""
    n = env.num_agents
    if n > MAX_EXACT_AGENTS:
        raise ValueError(f"exact_term enumerates 5^(n-1) joint actions; {n} agents is more "
                         f"than its limit of {MAX_EXACT_AGENTS}")
    actions = _as_actions(actions, (n,))
    if n == 1:
        return np.full(1, np.nan)
    others = np.stack(np.meshgrid(*[np.arange(NUM_ACTIONS)] * (n - 1), indexing="ij"),
                      -1).reshape(-1, n - 1)                         # (5^(n-1), n-1)
    term = np.empty(n)
    for i in range(n):
        joint = np.insert(others, i, actions[i], axis=1)             # (J, n)
        pos = np.broadcast_to(env.positions, (len(joint), n, 2))
        nxt, collided = _resolve(env.obstacles, pos, joint, env.conflict)
        r = step_rewards(env.rewards, env.dist, pos, nxt, joint, collided, env.goals)
        term[i] = np.delete(r, i, axis=1).mean(1).max()
    return term


def average_term(rewards, positions, radius: int | None = None) -> np.ndarray:
    """(..., n) Eq. (2): mean of the other agents' actual rewards this step;
    with a radius, only neighbours (positions before the step), as CoPO.
    Leading axes of `rewards` are independent samples of the same state."""
    rewards = _as_floats(rewards, "rewards")
    if rewards.ndim == 0:
        raise ValueError("rewards must have an agent axis (..., n), got a scalar")
    n = rewards.shape[-1]
    mask = ~np.eye(n, dtype=bool) if radius is None else neighbours(positions, radius)
    if len(mask) != n:
        raise ValueError(f"{n} agents' rewards but {len(mask)} positions")
    count = mask.sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, rewards @ mask.T / count, np.nan)


def shape(rewards, term, alpha: float) -> np.ndarray:
    """Eq. (1): (1 - alpha) r + alpha term; unshaped where the term is nan."""
    rewards, term = _as_floats(rewards, "rewards"), _as_floats(term, "term")
    if rewards.shape != term.shape:
        raise ValueError(f"rewards {rewards.shape} and term {term.shape} differ in shape")
    return _shape(rewards, term, _as_alpha(alpha))


def _shape(rewards: np.ndarray, term: np.ndarray, alpha: float) -> np.ndarray:
    return np.where(np.isnan(term), rewards, (1 - alpha) * rewards + alpha * term)


def _as_floats(values, what: str) -> np.ndarray:
    values = _as_array(values, what)
    if not (np.issubdtype(values.dtype, np.number) or values.dtype == bool):
        raise ValueError(f"{what} must be numbers, got dtype {values.dtype}")
    return values.astype(float)


def term_spread(env: GridEnv, agent: int, action: int, samples: int = 64, *,
                term: str = "average", rng=None, radius: int | None = None,
                epsilon: float | None = None) -> np.ndarray:
    """`samples` values of one agent's term with its action held fixed and the
    other agents' actions drawn: the instability of §IV-A measured. Each
    value is the term recomputed for that joint action. The others act
    uniformly (`epsilon` None) or epsilon-greedily along their shortest paths
    (the first shortening move in action order, stay on the goal).
    `term="average"`: Eq. (2) over the others' actual rewards (finish bonus
    included, as the env pays it), `radius` None = all others;
    `term="max"`: Eq. (5), `radius` None = d_n = 2. The state is not changed."""
    if term not in ("average", "max"):
        raise ValueError(f"term must be 'average' or 'max', got {term!r}")
    agent = _as_agent(env, agent)
    action = int(_as_actions(action, ()))
    samples = _as_int(samples, "samples", 1)
    if radius is not None:
        radius = _as_int(radius, "radius", 0)
    if epsilon is not None and not (_is_real(epsilon) and 0 <= epsilon <= 1):
        raise ValueError(f"epsilon must be None or a number in [0, 1], got {epsilon!r}")
    rng = np.random.default_rng(rng)
    n = env.num_agents
    joint = rng.integers(0, NUM_ACTIONS, (samples, n))
    if epsilon is not None:
        r, c = env.positions.T
        shortens = heuristic_maps(env.obstacles, env.dist)[np.arange(n), :, r, c]  # (n, 4)
        greedy = np.where(shortens.any(1), shortens.argmax(1) + 1, 0)
        joint = np.where(rng.random((samples, n)) < epsilon, joint, greedy)
    joint[:, agent] = action
    if term == "max":
        return _max_neighbour(env, joint.T, 2 if radius is None else radius)[agent]
    pos = np.broadcast_to(env.positions, (samples, n, 2))
    nxt, collided = _resolve(env.obstacles, pos, joint, env.conflict)
    r = step_rewards(env.rewards, env.dist, pos, nxt, joint, collided, env.goals)
    r[(nxt == env.goals).all((-1, -2))] = env.rewards.finish
    return average_term(r, env.positions, radius)[:, agent]


def predicted_extra_loss(spread_std, alpha: float, gamma: float = 0.99, n_step: int = 2):
    """The squared-error loss a zero-mean noisy term adds to an n-step TD
    target through Eq. (1): 1/2 alpha^2 sum_{l<n} gamma^(2l) Var(term), the
    term's noise at each rewarded step independent."""
    alpha = _as_alpha(alpha)
    std = _as_floats(spread_std, "spread_std")
    return 0.5 * alpha ** 2 * sum(gamma ** (2 * l) for l in range(n_step)) * std ** 2


def theorem1_tables(env: GridEnv, alpha: float, gamma: float = 0.99, tol: float = 1e-10) -> dict:
    """Theorem 1 (§IV-B, Appendix) solved exactly on a map small enough for
    value iteration over the joint state space of two agents.

    Q_tot(s, a1, a2): the optimal team Q, reward r1 + r2 (Table I, the
    finishing step pays each agent 3 and ends the episode). Q_i(s, a_i): the
    optimal Q of agent i's shaped reward, Eq. (1) with the exact term Eq. (3)
    (here max over a_j of r_j, finish bonus excluded as in exact_term), when
    i and the virtual agent of the others together maximise it (the
    theorem's Q^i): max over a_j of the joint-action Q of that reward.
    Returns states (Z, 2, 2), q_tot (Z, 5, 5), q_ind (2, Z, 5); terminal
    states (both on their goals) are left out, their values are 0."""
    if env.num_agents != 2:
        raise ValueError(f"theorem1_tables solves two agents, the env has {env.num_agents}")
    alpha = _as_alpha(alpha)
    if not (_is_real(gamma) and 0 <= gamma < 1):
        raise ValueError(f"gamma must be in [0, 1) for value iteration to converge, got {gamma!r}")
    free = np.argwhere(~env.obstacles)
    pairs = np.array([(a, b) for a in range(len(free)) for b in range(len(free)) if a != b])
    states = free[pairs]                                                 # (Z, 2, 2)
    states = states[~(states == env.goals).all((-1, -2))]
    Z, A = len(states), NUM_ACTIONS
    joint = np.stack(np.meshgrid(np.arange(A), np.arange(A), indexing="ij"), -1).reshape(-1, 2)
    pos = np.repeat(states, A * A, axis=0)                              # (Z*25, 2, 2)
    acts = np.tile(joint, (Z, 1))                                        # (Z*25, 2)
    nxt, collided = _resolve(env.obstacles, pos, acts, env.conflict)
    r = step_rewards(env.rewards, env.dist, pos, nxt, acts, collided, env.goals)  # (Z*25, 2)
    done = (nxt == env.goals).all((-1, -2))
    paid = np.where(done[:, None], env.rewards.finish, r)
    index = {tuple(p.ravel()): k for k, p in enumerate(states)}
    nxt_k = np.array([index.get(tuple(p.ravel()), -1) for p in nxt])    # -1: terminal
    r = r.reshape(Z, A, A, 2)                                            # [s, a1, a2, agent]
    term = np.stack([r[..., 1].max(2), r[..., 0].max(1)], 0)             # Eq. (3): (2, Z, A)

    def solve(reward):                                                   # reward (Z, A, A)
        q = np.zeros((Z, A, A))
        while True:
            v = np.append(q.reshape(Z, -1).max(1), 0.0)                  # v[-1]: terminal
            new = reward + gamma * np.where(done, 0.0, v[nxt_k]).reshape(Z, A, A)
            if np.abs(new - q).max() < tol:
                return new
            q = new

    paid = paid.reshape(Z, A, A, 2)
    q_tot = solve(paid.sum(-1))
    shaped = [(1 - alpha) * paid[..., 0] + alpha * term[0][:, :, None],     # Eq. (1), agent 1
              (1 - alpha) * paid[..., 1] + alpha * term[1][:, None, :]]     # ... and agent 2
    q_ind = np.stack([solve(shaped[0]).max(2), solve(shaped[1]).max(1)])
    return dict(states=states, q_tot=q_tot, q_ind=q_ind)


def igm(tables: dict, tol: float = 1e-9) -> dict:
    """Per state of theorem1_tables: `exists`, some pair of individually
    greedy actions is jointly optimal (the IGM condition as the proof states
    it); `every`, every such pair is (agents that break ties on their own
    still act optimally together)."""
    q_tot, q1, q2 = tables["q_tot"], *tables["q_ind"]
    best1 = q1 >= q1.max(1, keepdims=True) - tol                         # (S, 5)
    best2 = q2 >= q2.max(1, keepdims=True) - tol
    optimal = q_tot >= q_tot.reshape(len(q_tot), -1).max(1)[:, None, None] - tol
    greedy_pairs = best1[:, :, None] & best2[:, None, :]
    return dict(exists=(greedy_pairs & optimal).any((1, 2)),
                every=~(greedy_pairs & ~optimal).any((1, 2)))


class ShapedEnv:
    """A GridEnv whose step returns CoRS-shaped rewards, Eq. (1).

    `term="max"`: Eq. (5) with neighbourhood radius `radius` (d_n = 2);
    `term="average"`: Eq. (2) over all other agents, or over neighbours
    within `average_radius` if given; `term="none"`: plain DHC; `term="near"`:
    the control `near_term` (not the paper), with Eq. (5)'s neighbours.
    `info["raw_rewards"]` keeps the environment's own rewards and
    `info["term"]` the shaping term (nan where an agent had no neighbour).
    """

    def __init__(self, env: GridEnv, term: str = "max", alpha: float = PAPER_ALPHA,
                 radius: int = 2, average_radius: int | None = None):
        if not isinstance(env, GridEnv):
            raise ValueError(f"ShapedEnv wraps a GridEnv, got {type(env).__name__}")
        if term not in TERMS:
            raise ValueError(f"term must be one of {TERMS}, got {term!r}")
        self.env, self.term, self.alpha = env, term, _as_alpha(alpha)
        self.radius = _as_int(radius, "radius", 0)
        self.average_radius = (None if average_radius is None
                               else _as_int(average_radius, "average_radius", 0))

    def __getattr__(self, name):
        try:  # absent while copy and pickle rebuild the object: no recursion
            env = self.__dict__["env"]
        except KeyError:
            raise AttributeError(name) from None
        return getattr(env, name)

    def reset(self):
        return self.env.reset()

    def step(self, actions):
        before = self.env.positions
        if self.term == "max":  # from the state before the step
            term = max_neighbour_term(self.env, actions, self.radius)
        obs, raw, terminated, truncated, info = self.env.step(actions)
        if self.term == "average":
            term = average_term(raw, before, self.average_radius)
        elif self.term == "near":
            term = near_term(before, self.radius)
        elif self.term == "none":
            term = np.full(len(raw), np.nan)
        info = dict(info, raw_rewards=raw, term=term)
        return obs, _shape(raw, term, self.alpha), terminated, truncated, info
