"""Issue 42: MovingAI files in and out, POGEMA's metric names, CoRS as a PettingZoo
ParallelEnv (interop.py)."""
import copy
import json
import os
import warnings

import numpy as np
import pytest

import cors
import env as E
import evaluate
import interop

# 3 rows x 5 columns, so that a swapped x/y lands off the map: row y=1 is "S.@T.",
# blocked at (row 1, col 2) and (1, 3) and (2, 0)
MAP = "type octile\nheight 3\nwidth 5\nmap\n.G...\nS.@T.\nW...O\n"
SCEN = ("version 1\n"
        "0\tm.map\t5\t3\t4\t0\t0\t0\t4\n"      # agent 0: start (x=4, y=0) = (row 0, col 4)
        "0\tm.map\t5\t3\t1\t2\t4\t1\t4\n"      # agent 1: start (row 2, col 1), goal (row 1, col 4)
        "0\tm.map\t5\t3\t0\t1\t3\t2\t4\n")


def write(tmp_path, map_text=MAP, scen_text=SCEN):
    (tmp_path / "m.map").write_text(map_text)
    (tmp_path / "m.scen").write_text(scen_text)
    return tmp_path / "m.map", tmp_path / "m.scen"


def test_movingai_files_read_with_x_the_column_and_y_the_row(tmp_path):
    grid, starts, goals = E.load_movingai(*write(tmp_path), 2)
    assert grid.tolist() == [[0, 0, 0, 0, 0], [0, 0, 1, 1, 0], [1, 0, 0, 0, 1]]
    assert starts.tolist() == [[0, 4], [2, 1]] and goals.tolist() == [[0, 0], [1, 4]]
    assert E.load_movingai(*write(tmp_path), 3)[1].tolist() == [[0, 4], [2, 1], [1, 0]]
    E.GridEnv(grid, starts, goals)                       # a valid instance of this project


@pytest.mark.parametrize("map_text, scen_text, agents, message", [
    (MAP.replace("height 3", "height x"), SCEN, 2, "needs 'height H' and 'width W'"),
    (MAP.replace("map\n", "grid\n"), SCEN, 2, "no 'map' line"),
    (MAP.replace(".G...", ".G.."), SCEN, 2, r"row y=0 \(line 5\) has 4 cells, its header says width 5"),
    (MAP.replace(".G...", ".G.#."), SCEN, 2, r"row y=0 \(line 5\) has \['#'\]"),
    (MAP + "....\n", SCEN, 2, "height 3 in its header, 4 rows drawn"),
    (MAP, SCEN, 4, "3 entries, fewer than the 4 agents asked for"),
    (MAP, SCEN.replace("\t4\t0\t0\t0\t4", "\t5\t0\t0\t0\t4"), 1,
     r"entry 1: its start \(x=5, y=0\) is outside the 5x3 map"),
    (MAP, SCEN.replace("\t4\t0\t0\t0\t4", "\t4\t0\t2\t1\t4"), 1,
     r"entry 1: its goal \(x=2, y=1\) is on an obstacle"),
    (MAP, SCEN.replace("\t5\t3\t4\t0", "\t3\t5\t4\t0"), 1, "entry 1 is for a 3x5 map"),
    (MAP, SCEN.replace("\t1\t2\t4\t1", "\t4\t0\t4\t1"), 2,
     r"entries 1 and 2 share the start \(x=4, y=0\)"),
    (MAP, SCEN.replace("0\tm.map\t5\t3\t4\t0\t0\t0\t4", "0\tm.map\t5\t3\t4\t0\t0\t0"), 1,
     "entry 1 is not 'bucket map width height"),
    (MAP, "version 1\n", 1, "no entries"),
    (MAP.replace("height 3", "Height\t3").replace("map\n", "Map\n"), SCEN.replace("\t4\n", "\t4\t\n"),
     4, "3 entries, fewer than"),                  # any case, tabs, a trailing tab: still read
    (MAP, SCEN, 0, "agents must be an integer >= 1"),
])
def test_a_bad_movingai_file_is_refused_with_one_line(tmp_path, map_text, scen_text, agents,
                                                      message):
    with pytest.raises(ValueError, match=message) as caught:
        E.load_movingai(*write(tmp_path, map_text, scen_text), agents)
    assert "\n" not in str(caught.value)


def test_a_folder_fifo_or_binary_file_is_named(tmp_path):
    map_file, scen_file = write(tmp_path)
    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "bin.map").write_bytes(b"type octile\n\xff\xfe")
    for bad, message in ((tmp_path, "not a regular file"), (tmp_path / "fifo", "a FIFO"),
                         (tmp_path / "bin.map", "not an ASCII text file"),
                         (tmp_path / "nope.map", "no such file")):
        with pytest.raises(ValueError, match=message):
            E.load_movingai(bad, scen_file, 1)


def test_the_test_sets_round_trip_through_movingai_files(tmp_path):
    paths = E.write_movingai_testsets(tmp_path, limit=2)
    assert len(paths) == 2 * 2 * len(E.TESTSET_AGENTS[40])
    for n in E.TESTSET_AGENTS[40]:
        maps, starts, goals = E.load_instances(E.testset_path(40, n))
        for k in range(2):
            stem = tmp_path / f"40x40_{n}agents" / f"{k:03d}"
            grid, s, g = E.load_movingai(stem.with_suffix(".map"), stem.with_suffix(".scen"), n)
            assert (grid == maps[k]).all() and (s == starts[k]).all() and (g == goals[k]).all()
    lines = (tmp_path / "40x40_4agents" / "000.scen").read_text().splitlines()
    first = lines[1].split("\t")
    maps, starts, goals = E.load_instances(E.testset_path(40, 4))
    shortest = E.GridEnv(maps[0], starts[0], goals[0]).shortest_paths[0]
    assert lines[0] == "version 1" and first[1] == "000.map" and int(first[8]) == shortest
    assert int(first[0]) == shortest // 4


def test_evaluate_plays_a_movingai_map_and_names_pogemas_metrics(tmp_path, capsys):
    """--map/--scen/--agents: one row per agent count, one instance per scenario; the table's
    second header line and --json carry CSR, ISR, SoC and makespan."""
    grid = np.zeros((6, 8), np.uint8)
    grid[2, 1:7] = 1
    starts = [[[0, 0], [5, 7], [0, 7]], [[5, 0], [0, 3], [3, 3]]]
    goals = [[[0, 7], [5, 0], [4, 2]], [[5, 7], [1, 5], [0, 0]]]
    scens = [tmp_path / f"s{k}.scen" for k in range(2)]
    for k, scen in enumerate(scens):
        E.write_movingai(tmp_path / "m.map", scen, grid, starts[k], goals[k], write_map=k == 0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.map", "s0.scen", "s1.scen"]
    evaluate.main(["--policy", "greedy", "--map", str(tmp_path / "m.map"), "--scen",
                   *map(str, scens), "--agents", "2", "3", "--json", str(tmp_path / "r.json")])
    out = capsys.readouterr().out.splitlines()
    assert "(CSR)" in out[2] and "(makespan)" in out[2] and "(ISR)" in out[2] and "SoC" in out[1]
    rows = json.loads((tmp_path / "r.json").read_text())["results"]
    assert [(r["agents"], r["instances"]) for r in rows] == [(2, 2), (3, 2)]
    for r in rows:
        assert r["CSR"] == r["success"] and r["ISR"] == r["arrived"]
        assert r["makespan"] == r["average_steps"] and r["SoC"] == np.mean(r["soc"])
        assert r["scen"] == [str(s) for s in scens]
    # greedy on an open 6x8 map: every agent walks its shortest path, nobody meets
    lengths = [E.GridEnv(grid, starts[k][:2], goals[k][:2]).shortest_paths for k in range(2)]
    assert rows[0]["soc"] == [int(sum(d)) for d in lengths]
    assert rows[0]["steps"] == [int(max(d)) for d in lengths]


def test_sum_of_costs_counts_the_last_arrival_and_the_limit_for_who_never_arrives():
    """SoC (POGEMA's SumOfCostsAndMakespanMetric): each agent costs the step of its last
    arrival on its goal (one that leaves and comes back, its second), one that ends off it the
    episode's length. Checked against the recorded positions of random episodes."""
    grid = E.parse_map("...\n...")[0]
    envs = [E.GridEnv(grid, [[0, 0], [1, 2]], [[1, 1], [0, 2]], max_steps=12) for _ in range(40)]
    rollout = evaluate.run_envs(envs, "greedy", record=True, epsilon=1.0, seed=3)
    trace = np.stack(rollout.positions)                        # (T + 1, B, n, 2)
    on = (trace == np.array([[1, 1], [0, 2]])).all(-1)         # (T + 1, B, n)
    for k in range(len(envs)):
        T = rollout.steps[k]
        costs = []
        for i in range(2):
            path = on[:T + 1, k, i]
            costs.append(T if not path[-1] else
                         max(t for t in range(T + 1) if path[t] and (t == 0 or not path[t - 1])))
        assert rollout.soc[k] == sum(costs), k
    assert rollout.solved.any() and not rollout.solved.all()   # both kinds of episode
    assert (rollout.soc[~rollout.solved] > 0).all()
    assert rollout.steps.max() == 12


@pytest.mark.parametrize("argv, message", [
    (["--map", "x.map", "--agents", "4"], "--map, --scen and --agents go together"),
    (["--map", "x.map", "--scen", "x.scen", "--agents", "4", "--random", "40", "4"],
     "instead of --instances and --random"),
    (["--map", "x.map", "--scen", "x.scen", "--agents", "0"], "--agents: must be an integer >= 1"),
])
def test_evaluate_refuses_a_half_given_movingai_job(argv, message, capsys):
    with pytest.raises(SystemExit):
        evaluate.main(["--policy", "greedy", *argv])
    assert message in capsys.readouterr().err.strip().splitlines()[-1]


# ------------------------------------------------------------------ PettingZoo

def instance(seed=3, size=10, agents=4):
    maps, starts, goals = E.generate_instances(size, agents, 1, 0.2, seed=seed)
    return maps[0], starts[0], goals[0]


def test_the_parallel_env_passes_pettingzoos_own_api_and_seed_tests(capsys):
    from pettingzoo import ParallelEnv
    from pettingzoo.test import parallel_api_test, parallel_seed_test
    par = interop.parallel_env(*instance())
    assert isinstance(par, ParallelEnv) and par.possible_agents == [f"agent_{i}" for i in range(4)]
    with warnings.catch_warnings():
        warnings.simplefilter("error")              # any of the test's warnings fails too
        parallel_api_test(par, num_cycles=300)
    parallel_seed_test(lambda: interop.parallel_env(*instance()))
    from pettingzoo.test import api_test
    from pettingzoo.utils import parallel_to_aec
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")             # the AEC test's notes on Box bounds etc.
        api_test(parallel_to_aec(interop.parallel_env(*instance())), num_cycles=200)
    out = capsys.readouterr().out
    assert "Passed Parallel API test" in out and "Passed API test" in out


@pytest.mark.parametrize("term, alpha", [("max", cors.PAPER_ALPHA), ("max", 0.5),
                                         ("average", 0.5), ("near", 0.5), ("none", 0.0)])
def test_its_rewards_are_cors_step_by_step_on_a_recorded_episode(term, alpha):
    """A random episode through interop, and the same actions through env.GridEnv with the
    CoRS terms computed by cors.py's functions from the state before each step."""
    grid, starts, goals = instance(seed=5, size=8, agents=6)
    par = interop.parallel_env(grid, starts, goals, term=term, alpha=alpha, max_steps=60)
    obs, _ = par.reset(seed=11)
    plain = E.GridEnv(grid, starts, goals, max_steps=60)
    rng = np.random.default_rng(0)
    steps = 0
    while par.agents:
        assert all((obs[f"agent_{i}"] == o).all() for i, o in enumerate(plain.observe()))
        actions = rng.integers(5, size=6)
        before = copy.deepcopy(plain)
        obs, rewards, terminations, truncations, infos = par.step(
            {f"agent_{i}": int(a) for i, a in enumerate(actions)})
        _, raw, terminated, truncated, _ = plain.step(actions)
        if term == "max":
            shaping = cors.max_neighbour_term(before, actions)
        elif term == "average":
            shaping = cors.average_term(raw, before.positions)
        elif term == "near":
            shaping = cors.near_term(before.positions)
        expected = raw if term == "none" else cors.shape(raw, shaping, alpha)
        got = np.array([rewards[f"agent_{i}"] for i in range(6)])
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
        assert [infos[f"agent_{i}"]["raw_reward"] for i in range(6)] == raw.tolist()
        assert set(terminations.values()) == {terminated}
        assert set(truncations.values()) == {truncated}
        steps += 1
    assert steps == plain.t and (terminated or truncated)


def test_its_options_and_its_refusals():
    grid, starts, goals = instance()
    par = interop.parallel_env(grid, starts, goals)
    other = instance(seed=9)
    obs, _ = par.reset(options={"instance": other})
    assert (obs["agent_0"] == E.GridEnv(*other).observe()[0]).all()
    a, _ = par.reset(seed=4, options={"size": 12, "density": 0.2})
    b, _ = par.reset(seed=4, options={"size": 12, "density": 0.2})
    assert all((a[k] == b[k]).all() for k in a)
    with pytest.raises(ValueError, match=r"options\['instance'\] must be \(obstacles, starts"):
        par.reset(options={"instance": "junk"})
    with pytest.raises(ValueError, match="has 2 agents; this environment was made for 4"):
        par.reset(options={"instance": instance(agents=2)})
    par.reset()
    with pytest.raises(ValueError, match=r"missing \['agent_3'\]"):
        par.step({f"agent_{i}": 0 for i in range(3)})
    with pytest.raises(ValueError, match=r"unknown \['agent_9'\]"):
        par.step({**{f"agent_{i}": 0 for i in range(4)}, "agent_9": 0})
    with pytest.raises(ValueError, match="action"):
        par.step({f"agent_{i}": 7 for i in range(4)})
    with pytest.raises(ValueError, match="no agent 'agent_9'"):
        par.action_space("agent_9")
    with pytest.raises(ValueError, match="render_mode"):
        interop.parallel_env(grid, starts, goals, render_mode="human")
    with pytest.raises(ValueError, match="term must be one of"):
        interop.parallel_env(grid, starts, goals, term="sum")
    done = interop.parallel_env(grid, starts, goals, max_steps=1)
    done.reset()
    done.step({a: 0 for a in done.agents})
    assert done.agents == []
    with pytest.raises(ValueError, match="call reset"):
        done.step({})
    picture = interop.parallel_env(grid, starts, goals, render_mode="rgb_array")
    picture.reset()
    assert picture.render().ndim == 3 and picture.render().dtype == np.uint8


def test_the_shipped_movingai_files_are_what_their_seed_makes(tmp_path, monkeypatch):
    """experiments.movingai write, into a scratch folder: byte for byte the files under
    testsets/movingai/, each readable by env.load_movingai at its full 32 entries."""
    from experiments import movingai
    shipped = movingai.MOVINGAI_DIR
    monkeypatch.setattr(movingai, "MOVINGAI_DIR", tmp_path)
    movingai.write()
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted(p.name for p in shipped.iterdir()) and len(names) == 2 * 26
    assert all((tmp_path / n).read_bytes() == (shipped / n).read_bytes() for n in names)
    grid = movingai.maze_map(np.random.default_rng(0))
    labels = E.connected_components(grid)
    assert len(np.unique(labels[labels >= 0])) == 1          # a maze: one component
    for name in movingai.MAPS:
        map_file, scens = movingai.paths(name)
        E.load_movingai(map_file, scens[-1], movingai.ENTRIES)
