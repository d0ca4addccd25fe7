"""CoRS terms checked against the paper's worked examples (docs/design.md §2)."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import cors as C
import env as E
from conftest import make_env

S, U, D, L, R = range(5)
PAPER_COLUMNS = [U, D, L, R, S]  # Table II lists a^2 as up, down, left, right, wait

# Table II's layout (its figure is missing from the source): A^1 = agent 0
# with goal a up-right, so Up and Right both shorten its way; A^2 = agent 1 in
# a corridor (walls above and below), goal b to its right. A^1's Up enters
# the cell that A^2's Right enters.
TABLE_II = """
    .#..a
    .1..b
    .#0..
"""


def test_table_two():
    env = make_env(TABLE_II, rewards=E.Rewards(collision=-0.3))  # the table uses -0.3
    r2 = C.pair_rewards(env, 0, 1)
    np.testing.assert_allclose(r2[R, PAPER_COLUMNS], [-0.3, -0.3, -0.075, -0.070, -0.075])
    np.testing.assert_allclose(r2[U, PAPER_COLUMNS], [-0.3, -0.3, -0.075, -0.3, -0.075])
    table = C.max_neighbour_table(env)
    np.testing.assert_allclose(table[0, [R, U]], [-0.070, -0.075])      # max r^2
    np.testing.assert_allclose(table[0, [R, U]], r2[[R, U]].max(1))
    # A^1's own reward is -0.070 for both moves (A^2 answering with its best move).
    own = np.array([C.pair_rewards(env, 1, 0)[r2[a].argmax(), a] for a in (R, U)])
    np.testing.assert_allclose(own, [-0.070, -0.070])
    shaped = C.shape(own, table[0, [R, U]], alpha=0.5)
    np.testing.assert_allclose(shaped, [-0.070, -0.0725])
    # The paper's r~^1 column (-0.140, -0.145) is r^1 + max r^2, i.e. twice the
    # alpha = 1/2 value of Eq. (4): same ranking, Right preferred, twice the scale.
    np.testing.assert_allclose(2 * shaped, [-0.140, -0.145])


# Appendix B-A: A^1 (agent 0) goes right towards a; A^2 (agent 1) goes down
# towards b, unless it steps up into the cell A^1 enters.
INSTABILITY = """
    0.a
    .1.
    .b.
"""


def test_appendix_b_a_average_is_unstable_max_is_not():
    env = make_env(INSTABILITY)
    before = env.positions.copy()
    values = {}
    for name, a2 in (("pair 1", D), ("pair 2", U)):
        actions = np.array([R, a2])
        term = C.max_neighbour_term(env, actions)
        _, raw, *_ = env.step(actions)
        values[name] = (C.average_term(raw, before)[0], term[0])
        env.reset()
    assert values["pair 1"][0] == pytest.approx(-0.070)
    assert values["pair 2"][0] == pytest.approx(-0.5)                 # A^2 collides with A^1
    assert values["pair 1"][1] == values["pair 2"][1] == pytest.approx(-0.070)


# Appendix B-C on an open 3x4 grid: A^1 (0,0) -> a (1,2), A^2 (2,0) -> b (0,1).
CUMULATIVE = """
    0b..
    ..a.
    1...
"""


def run_appendix_b_c(moves):
    """A^1 plays `moves`, then stays; A^2 answers each step with its best
    reply (lowest action index on ties: staying before moving away).
    Returns A^1's own and shaped returns (gamma = 1, alpha = 1/2)."""
    env = make_env(CUMULATIVE)
    own = shaped = 0.0
    script = list(moves)
    while not (env.positions == env.goals).all():
        assert C.neighbours(env.positions)[0, 1]                       # neighbours throughout
        a1 = script.pop(0) if script else S
        a2 = int(C.pair_rewards(env, 0, 1)[a1].argmax())
        r1 = C.pair_rewards(env, 1, 0)[a2, a1]                        # Table I, no finish bonus
        term = C.max_neighbour_term(env, [a1, a2])[0]
        np.testing.assert_allclose(C.exact_term(env, [a1, a2])[0], term)  # n = 2: exact
        own += r1
        shaped += C.shape(r1, term, 0.5)
        env.step([a1, a2])
    return own, shaped


def test_appendix_b_c_cumulative_rewards():
    own1, shaped1 = run_appendix_b_c([R, D, R])                       # tau_1: A^1 gives way
    own2, shaped2 = run_appendix_b_c([D, R, R])                       # tau_2: A^1 blocks A^2
    assert own1 == pytest.approx(-0.21) and own2 == pytest.approx(-0.21)
    assert shaped1 == pytest.approx(-0.21)
    assert shaped2 == pytest.approx(-0.2475)


# ---------------------------------------------------------------- exact vs approximation

def random_env(seed, conflict):
    rng = np.random.default_rng(seed)
    size, n = int(rng.integers(3, 6)), int(rng.integers(2, 5))
    try:
        env = E.GridEnv.random(size, n, rng.uniform(0, 0.3), seed=rng, conflict=conflict)
    except ValueError:
        return None, None
    for _ in range(int(rng.integers(0, 4))):                          # mix the state a little
        env.step(rng.integers(0, 5, n))
        if env.done:
            env.reset()
    return env, rng.integers(0, 5, n)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(["paper", "dhc"]))
def test_exact_never_exceeds_max_neighbour_when_all_are_neighbours(seed, conflict):
    # With more agents on the map, the set of agents that bounce can only
    # grow, so r_j with everyone acting is at most r_j when only i and j act
    # with the same a_j (a collision is the table's lowest reward, and a
    # move's reward depends on j's own move alone). Hence for every joint
    # a_-i: mean_j r_j <= mean_j max_aj r_j(a_i, a_j), and so is its max:
    # Eq. (3) <= Eq. (5) whenever every other agent is a neighbour.
    env, actions = random_env(seed, conflict)
    if env is None:
        return
    exact, approx = C.exact_term(env, actions), C.max_neighbour_term(env, actions)
    everyone = C.neighbours(env.positions).sum(1) == env.num_agents - 1
    assert (exact[everyone] <= approx[everyone] + 1e-12).all()


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_exact_equals_max_neighbour_for_two_neighbours(seed):
    rng = np.random.default_rng(seed)
    env = E.GridEnv.random(4, 2, 0.1, seed=rng)
    actions = rng.integers(0, 5, 2)
    if C.neighbours(env.positions)[0, 1]:
        np.testing.assert_allclose(C.exact_term(env, actions), C.max_neighbour_term(env, actions))


def test_exact_term_refuses_many_agents():
    env = E.GridEnv.random(10, C.MAX_EXACT_AGENTS + 1, 0.0, seed=0)
    with pytest.raises(ValueError, match=f"limit of {C.MAX_EXACT_AGENTS}"):
        C.exact_term(env, np.zeros(env.num_agents, int))


# ---------------------------------------------------------------- degenerate cases

def test_no_neighbours_leaves_rewards_unshaped():
    env = make_env("0...1")
    term = C.max_neighbour_term(env, [R, L])
    assert np.isnan(term).all()
    np.testing.assert_array_equal(C.shape([-0.07, -0.07], term, 0.5), [-0.07, -0.07])
    assert np.isnan(C.average_term([-0.07, -0.07], env.positions, radius=2)).all()
    np.testing.assert_allclose(C.average_term([-0.07, -0.5], env.positions), [-0.5, -0.07])


def test_all_agents_on_goals():
    env = make_env("0.\n1.", default_goal=[(0, 0), (1, 0)])
    table = C.max_neighbour_table(env)
    # Whatever i does, j's best is to stay on its goal (0), unless i's move
    # makes staying impossible -- it cannot: a stayer is never moved.
    np.testing.assert_allclose(table, 0.0)


def test_agent_boxed_in_by_obstacles():
    env = make_env("""
        .#...
        #0#1.
        .#...
    """, default_goal=[(1, 1), (0, 4)])                               # 0 sits on its goal
    np.testing.assert_allclose(C.pair_rewards(env, 1, 0), [[0, -0.5, -0.5, -0.5, -0.5]] * 5)
    np.testing.assert_allclose(C.max_neighbour_table(env)[1], 0.0)     # 0's best: stay
    assert C.neighbours(env.positions)[0, 1]


def test_neighbours_radius():
    pos = np.array([[0, 0], [1, 1], [0, 3], [2, 0]])
    nb = C.neighbours(pos)
    assert nb.tolist() == [[False, True, False, True], [True, False, False, True],
                           [False, False, False, False], [True, True, False, False]]


# ---------------------------------------------------------------- rollouts

@pytest.mark.parametrize("term", C.TERMS)
def test_shaped_env_records_raw_and_shaped(term):
    rng = np.random.default_rng(0)
    env = E.GridEnv.random(8, 6, 0.2, seed=1)
    shaped_env = C.ShapedEnv(E.GridEnv.random(8, 6, 0.2, seed=1), term=term, alpha=0.3)
    for _ in range(20):
        actions = rng.integers(0, 5, 6)
        if term == "max":
            want_term = C.max_neighbour_term(env, actions)
        before = env.positions.copy()
        _, raw, *_ = env.step(actions)
        _, shaped, *_, info = shaped_env.step(actions)
        if term == "average":
            want_term = C.average_term(raw, before)
        elif term == "none":
            want_term = np.full(6, np.nan)
        elif term == "near":
            want_term = C.near_term(before)
        np.testing.assert_array_equal(info["raw_rewards"], raw)
        np.testing.assert_array_equal(info["term"], want_term)
        np.testing.assert_allclose(shaped, C.shape(raw, want_term, 0.3))
        if env.done:
            break


def test_term_spread():
    env = E.GridEnv.random(10, 10, 0.2, seed=4)
    for _ in range(5):
        env.step(np.random.default_rng(1).integers(0, 5, 10))
    before = env.positions.copy()
    busy = int(C.neighbours(env.positions).sum(1).argmax())
    spread_avg = C.term_spread(env, busy, R, 200, rng=0)
    spread_max = C.term_spread(env, busy, R, 200, term="max", rng=0)
    assert spread_avg.std() > 0.01 and np.ptp(spread_max) == 0
    joint = np.random.default_rng(3).integers(0, 5, 10)
    joint[busy] = R
    assert spread_max[0] == C.max_neighbour_term(env, joint)[busy]   # recomputed, not assumed
    # others on their shortest paths: no spread when they never explore, some when they do
    assert np.ptp(C.term_spread(env, busy, R, 50, rng=0, epsilon=0.0)) == 0
    assert C.term_spread(env, busy, R, 400, rng=0, epsilon=0.4).std() > 0
    assert (env.positions == before).all()
    with pytest.raises(ValueError, match="epsilon"):
        C.term_spread(env, 0, 0, epsilon=2)
    with pytest.raises(ValueError, match="term"):
        C.term_spread(env, 0, 0, term="exact")


def test_predicted_extra_loss_of_a_noisy_term():
    """The one-step estimate against a simulation: shaping noise of std s at
    weight alpha enters a 2-step target twice (gamma^0, gamma^1); the extra
    mean Huber loss (1/2 e^2 for small e) of a learner that fits the mean is
    1/2 E[(alpha e_0 + gamma alpha e_1)^2]."""
    rng = np.random.default_rng(0)
    for s, alpha, gamma, n_step in ((0.063, 0.1675, 0.99, 2), (0.1, 0.5, 0.9, 1),
                                    (0.05, 0.3, 0.95, 3)):
        noise = rng.normal(0, s, (200_000, n_step))
        err = alpha * (noise * gamma ** np.arange(n_step)).sum(1)
        simulated = np.mean(0.5 * err ** 2)
        assert C.predicted_extra_loss(s, alpha, gamma, n_step) == pytest.approx(simulated,
                                                                                rel=0.02)
    assert C.predicted_extra_loss(0.0, 0.5) == 0


def test_neighbour_pairs_match_neighbours():
    env = E.GridEnv.random(20, 60, 0.1, seed=2)
    i, j = C._neighbour_pairs(env.positions, 2, env.obstacles.shape)
    want = C.neighbours(env.positions)
    got = np.zeros_like(want)
    got[i, j] = True
    np.testing.assert_array_equal(got, want)
    assert len(i) == want.sum()


CORRIDOR_WITH_POCKET = """
....
#.##
"""


def test_theorem1_igm_on_a_map_solved_exactly():
    grid, _, _ = E.parse_map(CORRIDOR_WITH_POCKET)
    env = E.GridEnv(grid, [[0, 0], [0, 3]], [[0, 3], [0, 0]])
    half, selfish = C.theorem1_tables(env, 0.5), C.theorem1_tables(env, 0.0)
    assert len(half["states"]) == 5 * 4 - 1             # ordered pairs of free cells, minus the goal state
    # alpha = 1/2: in every state each agent's greedy action is part of a jointly optimal action
    assert C.igm(half)["every"].all()
    # alpha = 0: in some states an agent's own optimum assumes the other yields, and they clash
    assert not C.igm(selfish)["every"].all() and C.igm(selfish)["exists"].all()


def test_theorem1_tables_use_the_exact_term():
    grid, _, _ = E.parse_map(CORRIDOR_WITH_POCKET)
    env = E.GridEnv(grid, [[0, 0], [0, 3]], [[0, 3], [0, 0]])
    alpha = 0.3
    t = C.theorem1_tables(env, alpha, gamma=0.0)       # gamma 0: Q is the one-step reward
    for k in (0, 7, 15):
        state = t["states"][k]
        probe = E.GridEnv(grid, state, env.goals)
        for a1 in range(5):
            # agent 1's shaped Q with gamma 0: max over a2 of Eq. (1) with the exact term (Eq. 3)
            want = -np.inf
            for a2 in range(5):
                probe.reset()
                _, raw, done, _, _ = probe.step([a1, a2])
                term = C.exact_term(E.GridEnv(grid, state, env.goals), [a1, a2])[0]
                want = max(want, C.shape(raw[:1], [term], alpha)[0])
            assert t["q_ind"][0, k, a1] == pytest.approx(want)
    with pytest.raises(ValueError, match="gamma"):
        C.theorem1_tables(env, 0.5, gamma=1.0)
    with pytest.raises(ValueError, match="two agents"):
        C.theorem1_tables(E.GridEnv(grid, [[0, 0], [0, 1], [0, 2]], [[0, 3], [1, 1], [0, 0]]), 0.5)


def test_near_control_costs_a_constant_where_eq5_has_neighbours():
    # Not the paper: the control of docs/experiments/near_control.md. Its neighbour set is
    # Eq. (5)'s (Manhattan distance <= 2), its value Table I's step cost, nan elsewhere.
    pos = np.array([[0, 0], [1, 1], [5, 5], [5, 7], [9, 0]])
    term = C.near_term(pos)
    np.testing.assert_array_equal(term[:4], [C.NEAR_COST] * 4)
    assert np.isnan(term[4])
    e = make_env("""
        ......
        0.1..2
    """)
    shaped = C.ShapedEnv(e, "near", 0.5)
    _, r, _, _, info = shaped.step([0, 0, 0])              # everyone stays
    near = ~np.isnan(info["term"])
    assert near.tolist() == [True, True, False]
    np.testing.assert_allclose(r[near], 0.5 * info["raw_rewards"][near] + 0.5 * C.NEAR_COST)
    assert r[2] == info["raw_rewards"][2]
    with pytest.raises(ValueError, match="value must be a number"):
        C.near_term(pos, value="x")
