"""The cooperation benchmark (experiments/coop_maps.py): shipped instance files match
their seeds, the two-agent optimum and who must give way on cases worked by hand."""
import csv

import numpy as np
import pytest

import env as E
import evaluate
import run_folder
from experiments import coop, coop_maps, small_iql


@pytest.mark.parametrize("split", list(coop_maps.SPLITS))
def test_shipped_instance_files_are_their_seeds(split):
    seed, count = coop_maps.SPLITS[split]
    for name in coop_maps.NAMES:
        stored = E.load_instances(coop_maps.split_path(split, name))
        for got, want in zip(stored, coop_maps.instances(name, count, seed)):
            np.testing.assert_array_equal(got, want)
        evaluate.make_envs(*stored, 64, where=name)      # every instance a valid environment


def test_splits_differ_and_instances_stand_alone():
    a = coop_maps.instances("door", 5, coop_maps.SPLITS["val"][0])
    b = coop_maps.instances("door", 5, coop_maps.SPLITS["test"][0])
    assert not np.array_equal(a[1], b[1])
    third = coop_maps.instance("door", np.random.default_rng(
        [coop_maps.SPLITS["val"][0], coop_maps.NAMES.index("door"), 2]))
    np.testing.assert_array_equal(third[1], a[1][2])


def test_bay_optimum_and_who_gives_way_by_hand():
    grid, cells = coop_maps.drawn("bay")
    # agent 0 stands on its goal under the bay; agent 1 walks the corridor's 10 cells
    starts, goals = np.array([(1, 5), (1, 0)]), np.array([(1, 5), (1, 10)])
    best = coop_maps.optimum(grid, starts, goals, coop_maps.marks("bay", starts))
    assert best["makespan"] == 10          # agent 0 steps up and back while agent 1 passes
    assert best[0] == 10 and best[1] > 10  # agent 1 in the bay first costs more
    assert coop_maps.should_give_way("bay", grid, starts, goals) == 0


def test_a_corridor_without_a_bay_has_no_solution():
    grid = np.zeros((1, 5), bool)
    best = coop_maps.optimum(grid, [(0, 0), (0, 4)], [(0, 4), (0, 0)], limit=20)
    assert best["makespan"] is None


def test_gave_way_reads_the_recorded_episode():
    # pocket: agent 1 steps into the pocket (0, 5) at step 2, agent 0 never does
    pos = np.array([[(1, 3), (1, 6)], [(1, 4), (1, 5)], [(1, 4), (0, 5)], [(1, 5), (0, 5)]])
    assert coop_maps.gave_way("pocket", pos) == 1
    # door: the agent that passes the door second gave way
    door = np.array([[(2, 3), (2, 6)], [(2, 4), (2, 5)], [(2, 5), (1, 5)], [(2, 6), (2, 4)]])
    assert coop_maps.gave_way("door", door) == 1
    assert coop_maps.gave_way("cross", door) is None
    # door: agent 0 steps onto the door and back, agent 1 crosses first, then agent 0
    back = np.array([[(2, 3), (2, 6)], [(2, 4), (2, 5)], [(2, 3), (1, 5)], [(1, 3), (2, 5)],
                     [(1, 3), (2, 4)], [(1, 3), (2, 3)], [(2, 4), (3, 3)], [(2, 5), (3, 3)]])
    assert coop_maps.gave_way("door", back) == 0
    assert coop_maps.gave_way("bay", pos[:1]) is None      # no one on the bay cell


def test_seeds_argument():
    from experiments.runner import seeds_arg, split_seeds
    assert seeds_arg("0-3") == [0, 1, 2, 3]
    assert seeds_arg("2,5") == [2, 5]
    assert split_seeds(["none", "max0.5", "--seeds", "1-2"]) == (["none", "max0.5"], [1, 2])
    assert split_seeds(["none"]) == (["none"], [0])
    with pytest.raises(ValueError, match="--seeds must look like"):
        seeds_arg("a-b")
    for bad in ("5-3", "0,0"):
        with pytest.raises(ValueError, match="need distinct seeds"):
            seeds_arg(bad)
    with pytest.raises(ValueError, match="--seeds needs a value"):
        split_seeds(["base", "--seeds"])


def test_stored_references_are_what_the_code_computes():
    """results/coop/references_test.json (notebook 04's table) for the bay and door maps."""
    import json
    stored = json.loads((coop.RESULTS / "references_test.json").read_text())
    for name in ("bay", "door"):
        maps, starts, goals = E.load_instances(coop_maps.split_path("test", name))
        greedy = evaluate.run_instances(maps, starts, goals, "greedy", coop.STEPS)
        assert stored[name]["greedy"]["success"] == pytest.approx(greedy.solved.mean())
        first = list(zip(maps, starts, goals))[:40]            # the searches: 40 of 200
        assert stored[name]["should_give_way"][:40] == [
            coop_maps.should_give_way(name, m, s, g) for m, s, g in first]
        assert stored[name]["optimum"][:40] == [coop_maps.optimum(m, s, g)["makespan"]
                                                for m, s, g in first]


def test_optimal_q_of_one_agent_by_hand():
    best, stay = small_iql.optimal_q([1, 2], gamma=0.99)
    np.testing.assert_allclose(best, [3.0, -0.070 + 0.99 * 3.0])
    np.testing.assert_allclose(stay, [-0.075 + 0.99 * 3.0, -0.075 + 0.99 * (-0.070 + 0.99 * 3.0)])


def test_stalls_of_the_stored_first_rung_policy(capsys):
    """docs/experiments/first_rung.md quotes these lines of `small_iql stalls`."""
    small_iql.stalls(small_iql.RESULTS / "policies" / "act16-lr-long_s0.pt")
    out = capsys.readouterr().out
    assert "greedy (the test protocol): 76% solved" in out
    assert "stall escape after 4 steps: 90% solved" in out
    assert "failed: 12 of 50" in out
    assert out.count("stands still") == 7


def test_compare_pairs_the_stored_first_rung_seeds(capsys):
    """docs/experiments/first_rung.md's discount, replay-ratio, n-step, width and exploration
    comparisons: the stored logs give their numbers. Each row: the pair, its seeds, where
    its interval lies against 0 (above, below, or across), and the line first_rung.md quotes."""
    for a, b, seeds, side, line in (
            ("act16-lr-long", "act16-lr-gamma95-long", 6, None,
             "+9.2 points over 6 seeds, 95 % interval +3.8 to +14.6"),
            ("act16-lr-gamma95-long", "act16-lr-gamma90-long", 6, "across",
             "-1.2 points over 6 seeds, 95 % interval -7.4 to +5.0"),
            ("act16-lr-gamma95-long", "act8-gamma95-long", 3, "below",
             "-18.9 points over 3 seeds, 95 % interval -33.4 to -4.5"),
            ("act16-lr-gamma95-long", "nstep1-gamma95-long", 3, "across",
             "-7.9 points over 3 seeds, 95 % interval -25.4 to +9.6"),
            ("act16-lr-gamma95-long", "wide-gamma95-long", 6, "above",
             "+6.1 points over 6 seeds, 95 % interval +1.6 to +10.5"),
            ("act16-lr-gamma95-long", "eps3-gamma95-long", 6, "across",
             "+3.7 points over 6 seeds, 95 % interval -1.3 to +8.7"),
            ("wide-gamma95-long", "wide-decay", 6, "across",
             "-2.2 points over 6 seeds, 95 % interval -7.8 to +3.4"),
            ("wide-gamma95-long", "wide-eps3", 6, "across",
             "-2.1 points over 6 seeds, 95 % interval -5.5 to +1.3"),
            ("wide-gamma95-long", "wider-gamma95-long", 6, "across",
             "+1.3 points over 6 seeds, 95 % interval -4.5 to +7.1"),
            ("wide-gamma95-long", "wide-h256", 6, "across",
             "+1.6 points over 6 seeds, 95 % interval -1.7 to +4.9")):
        r = small_iql.compare(a, b)
        assert r["seeds"] == seeds, (a, b)
        assert side is None or {"above": r["ci_low"] > 0, "below": r["ci_high"] < 0,
                                "across": r["ci_low"] < 0 < r["ci_high"]}[side], (a, b)
        assert line in capsys.readouterr().out, (a, b)
    small_iql.main(["compare", "act16-lr-gamma95-long", "wide-gamma95-long", "--seeds", "3-5"])
    assert "+4.3 points over 3 seeds, 95 % interval -10.1 to +18.6" in capsys.readouterr().out
    with pytest.raises(ValueError, match="share 1 seeds"):
        small_iql.compare("act16-lr-long", "act16-lr-nstep8")


def test_fresh_plays_a_runs_last_policy_on_unseen_instances(tmp_path, monkeypatch, capsys):
    """`small_iql fresh` finds a run's finished policy under runs/, plays it greedy on instances
    that are not the validation set's, and keeps one row per (run, seed, instances) in
    small_iql_fresh.csv."""
    import csv
    import shutil
    monkeypatch.setattr(small_iql, "ROOT", tmp_path)
    with pytest.raises(FileNotFoundError, match="run act16-lr-long --seeds 0"):
        small_iql.fresh("act16-lr-long", [0], instances=4)
    run_dir = tmp_path / "runs" / "small_iql" / "act16-lr-long_s0"
    run_dir.mkdir(parents=True)
    stored = small_iql.RESULTS / "policies"
    shutil.copy(stored / "act16-lr-gamma95-long_s3.pt", run_dir / "policy.pt")
    with pytest.raises(ValueError, match="not the end of the run logged"):    # another run's
        small_iql.fresh("act16-lr-long", [0], instances=4)
    shutil.copy(stored / "act16-lr-long_s0.pt", run_dir / "policy.pt")
    (tmp_path / "results").mkdir()
    with open(tmp_path / "results" / "small_iql_fresh.csv", "w") as f:
        f.write("run,seed,instances,instance_seed,success,half_width,validation_endpoint\n"
                "other,0,9,1,0.5,0.1,0.5\nact16-lr-long,0,20,4242,0.0,0.0,0.0\n"
                "act16-lr-long,0,500,4242,0.0,0.0,0.0\n")
    small_iql.main(["fresh", "act16-lr-long", "--instance-seed", "5151", "--seeds", "0",
                    "--instances", "12"])
    row, = small_iql.fresh("act16-lr-long", [0], instances=20)
    assert row["instance_seed"] == small_iql.FRESH_SEED
    assert 0 < row["success"] <= 1
    assert "act16-lr-long seed 0:" in capsys.readouterr().out
    with open(tmp_path / "results" / "small_iql_fresh.csv") as f:
        rows = [(r["run"], r["instance_seed"], r["instances"]) for r in csv.DictReader(f)]
    assert rows == [("other", "1", "9"), ("act16-lr-long", "4242", "500"),
                    ("act16-lr-long", "5151", "12"), ("act16-lr-long", "4242", "20")]
    with pytest.raises(ValueError, match="--instances: must be an integer >= 1"):
        small_iql.main(["fresh", "act16-lr-long", "--instances", "0"])


def test_fresh_instances_are_not_the_validation_set():
    """The fresh instance seeds (4242, and 5151 for the confirmation) draw none of the first
    rung's 50 validation instances (seed 777)."""
    import env

    def triples(seed, n):
        maps, starts, goals = env.generate_instances(10, 1, n, env.TESTSET_DENSITY, seed)
        return {(m.tobytes(), s.tobytes(), g.tobytes()) for m, s, g in zip(maps, starts, goals)}
    validation = triples(777, 50)
    for seed in (small_iql.FRESH_SEED, 5151):
        assert len(triples(seed, 500)) == 500 and not validation & triples(seed, 500)


def test_small_map_runs_train_and_play_float32_on_a_bf16_cpu_too(monkeypatch):
    """Training and play of every small-map run pin the encoder to float32, `auto`'s choice
    on the AVX2 CPUs of their first runs; a CPU with native bf16 would pick bf16."""
    import model
    import train as T
    from experiments.runner import ROOT, small_map_policy
    monkeypatch.setattr(model, "native_bf16", lambda device="cpu": True)
    for flags in (coop.RECIPE + coop.MIXTURE + coop.ARMS["max0.5"], small_iql.BASE):
        args, overrides = T.parse_args(flags)
        cfg = T.make_config(args.preset or "cpu", **overrides)
        assert model.resolve_precision(cfg.precision) == "float32"
    assert small_map_policy(ROOT / coop.START).precision == "float32"   # run, fresh, replay
    assert model.load_policy(ROOT / coop.START)[0].precision == "bf16"  # what it guards against


def test_the_recipe_starts_from_the_second_rung_and_pilots_stay_apart(monkeypatch, tmp_path):
    """coop.RECIPE's --init is a shipped policy whose network the recipe's flags build
    (train.py refuses a mismatch), and `pilot` writes under pilots/, which `finished` never reads."""
    import train as T
    from experiments.runner import ROOT
    assert coop.RECIPE[coop.RECIPE.index("--init") + 1] == coop.START
    assert coop.RECIPE[coop.RECIPE.index("--preset") + 1] == "cpu"
    assert "--channels" not in coop.RECIPE and "--hidden" not in coop.RECIPE
    T.initial_network(T.make_config("cpu", init=str(ROOT / coop.START)), "cpu")  # no mismatch
    calls = []
    monkeypatch.setattr(coop, "train_run", lambda flags, out, log, claims=(): calls.append((flags, out, log)))
    coop.main(["pilot", "none", "max0.5", "--seeds", "100", "--name", "try"])
    assert [c[2].relative_to(coop.RESULTS).as_posix() for c in calls] == [
        "pilots/try_none_s100.csv", "pilots/try_max0.5_s100.csv"]
    assert calls[0][0][-2:] == ["--seed", "100"]
    assert " ".join(coop.ARMS["max0.5"]) in " ".join(calls[1][0])
    monkeypatch.setattr(coop, "RESULTS", tmp_path / "coop")       # a pilot's file lands apart
    (tmp_path / "coop" / "pilots").mkdir(parents=True)
    (tmp_path / "coop" / "pilots" / "try_none_s100.json").write_text("{}")
    assert coop.finished() == {}
    coop.main(["pilot", "none", "--seeds", "7", "--", "--updates", "5"])
    assert calls[-1][0][-4:] == ["--updates", "5", "--seed", "7"]
    assert calls[-1][2].name == "pilot_none_s7.csv"
    with pytest.raises(ValueError, match="for `pilot` only"):
        coop.main(["run", "none", "--seeds", "0", "--", "--updates", "5"])


def test_bay_table_pairs_seeds_and_counts_who_gives_way(tmp_path, monkeypatch, capsys):
    """The bay study's table from per-seed files: success per seed, the paired difference
    against none (t interval, exact sign-flip p), and the share where agent 0 gave way."""
    import json
    monkeypatch.setattr(coop, "RESULTS", tmp_path / "coop")
    (tmp_path / "coop" / "bay").mkdir(parents=True)
    (tmp_path / "coop" / "references_test.json").write_text(
        json.dumps({"bay": {"should_give_way": [0] * 4}}))     # the fake results' 4 instances
    solved = {"none": [0.5, 0.25, 0.0], "max0.5": [1.0, 0.75, 0.5], "near0.5": [1.0, 0.5, 0.5]}
    for arm, shares in solved.items():
        for seed, share in enumerate(shares):
            ok = [1] * int(4 * share) + [0] * (4 - int(4 * share))
            test = {"bay": dict(solved=ok, steps=[9 if o else 64 for o in ok],
                                gave_way=[0 if arm == "max0.5" or k else 1
                                          for k, o in enumerate(ok)])}
            (tmp_path / "coop" / "bay" / f"{arm}_s{seed}.json").write_text(
                json.dumps(dict(arm=arm, seed=seed, test=test)))
    done = coop.bay_table()
    out = capsys.readouterr().out
    assert done["max0.5"][1]["success"] == 0.75 and done["none"][2]["success"] == 0.0
    assert "| none | 3 | 50.0 25.0 0.0 | 25.0 ± 62.1 %* |" in out
    assert "* the t interval leaves 0-100 %" in out          # the star explained
    assert "| max0.5 | none | 3 | +50.0 | [+50.0, +50.0] | 0.250 |" in out   # 2 of 8 sign patterns
    assert "| near0.5 | none | 3 | +41.7 |" in out
    assert "| near0.5 | max0.5 | 3 | -8.3 |" in out         # the control, read against Eq. 5 too
    assert done["none"][0]["right_agent_gives_way"] == 0.5
    assert done["max0.5"][0]["right_agent_gives_way"] == 1
    assert (tmp_path / "coop_bay.csv").is_file() and (tmp_path / "coop_bay_paired.csv").is_file()


def test_the_pocket_study_counts_the_agent_with_slack(tmp_path, monkeypatch, capsys):
    """On pocket the agent that should give way differs by instance (coop_maps.should_give_way):
    the share compares each solved episode with its own instance, leaving out instances where
    either choice is optimal; `pocket` runs the recipe on pocket's files alone."""
    import json
    monkeypatch.setattr(coop, "RESULTS", tmp_path / "coop")
    (tmp_path / "coop" / "pocket").mkdir(parents=True)
    (tmp_path / "coop" / "references_test.json").write_text(
        json.dumps({"pocket": {"should_give_way": [0, 1, None, 1]}}))
    for arm, gave in (("none", [0, 0, 1, 0]), ("max0.5", [0, 1, 0, 1])):
        for seed in (0, 1):
            solved = [1, 1, 1, seed]           # seed 0 fails the fourth instance
            test = {"pocket": dict(solved=solved, steps=[10, 10, 10, 10 if seed else 64],
                                   gave_way=gave)}
            (tmp_path / "coop" / "pocket" / f"{arm}_s{seed}.json").write_text(
                json.dumps(dict(arm=arm, seed=seed, test=test)))
    done = coop.study_table("pocket")
    out = capsys.readouterr().out
    assert "agent 0 on 1, agent 1 on 2, either on 1" in out
    assert done["none"][0]["right_agent_gives_way"] == 0.5      # right on 1 of instances 0, 1
    assert done["none"][1]["right_agent_gives_way"] == 1 / 3    # and wrong on instance 3
    assert done["max0.5"][1]["right_agent_gives_way"] == 1.0
    assert done["none"][0]["agent0_gives_way"] == 2 / 3 and done["max0.5"][1]["agent0_gives_way"] == 0.5
    assert (tmp_path / "coop_pocket.csv").is_file()
    calls = []
    monkeypatch.setattr(coop, "train_run",
                        lambda flags, out, log, claims=(): calls.append((flags, out, log)) or out)
    monkeypatch.setattr(coop.model, "load_policy", lambda path, **_: (_ for _ in ()).throw(
        RuntimeError("stop here")))
    with pytest.raises(RuntimeError, match="stop here"):
        coop.main(["pocket", "max0.5", "--seeds", "2"])
    flags, out_dir, log = calls[0]
    assert flags[-len(coop.alone("pocket")) - 2:-2] == coop.alone("pocket")
    assert "testsets/coop/train/pocket.npz" in flags and flags[-2:] == ["--seed", "2"]
    assert log.relative_to(coop.RESULTS).as_posix() == "pocket/logs/max0.5_s2.csv"
    with pytest.raises(ValueError, match="unknown or no arms"):
        coop.main(["pocket", "average0.1675", "--seeds", "0"])
    (tmp_path / "coop" / "references_test.json").write_text(
        json.dumps({"pocket": {"should_give_way": [0, 1, None]}}))
    with pytest.raises(ValueError, match="4 test episodes, but the references hold 3"):
        coop.study_table("pocket")


def test_pocket_one_step_shows_the_standoff_costs_both():
    """lessons_04.pocket_choice (notebook 04 part 6, docs/experiments/pocket.md): under plain
    rewards staying and stepping aside cost agent 0 the same; Eq. 5 tilts it by alpha x 0.005."""
    import sys
    from experiments.runner import ROOT
    sys.path.insert(0, str(ROOT / "notebooks"))
    import lessons_04 as lessons
    text = lessons.pocket_choice()
    assert "| stay | wait | -0.075 | -0.075 | -0.075 | -0.0750 / -0.0750 |" in text
    assert text.splitlines()[4].startswith("| up | wait | -0.075 | -0.075 | -0.070 |")
    assert text.splitlines()[4].endswith("-0.0750 / -0.0725 |")


def test_door_one_step_is_pocket_s_with_a_step_back(monkeypatch):
    """lessons_04.door_choice (docs/experiments/door.md): agent 0 in the door gives way by
    stepping back left; under plain rewards that costs it what blocking costs, and `door`
    runs the recipe on door's files alone."""
    import sys
    from experiments.runner import ROOT
    sys.path.insert(0, str(ROOT / "notebooks"))
    import lessons_04 as lessons
    from experiments import coop_maps
    assert coop_maps.drawn("door")[1].tolist() == [[2, 4]]      # (2, 4) is the door cell
    lines = lessons.door_choice().splitlines()
    assert lines[4].startswith("| left | wait | -0.075 | -0.075 | -0.070 |")
    assert lines[3].startswith("| stay | push left | -0.075 | -0.500 | -0.075 |")
    assert lines[4].endswith("-0.0750 / -0.0725 |")
    calls = []
    monkeypatch.setattr(coop, "run_study", lambda *a: calls.append(a))
    coop.main(["door", "none", "max0.5", "--seeds", "0-1"])
    assert calls == [("door", "none", 0), ("door", "max0.5", 0), ("door", "none", 1),
                     ("door", "max0.5", 1)]
    assert "testsets/coop/val/door.npz" in coop.alone("door")


def test_a_bay_seed_leaves_its_result_and_policy_in_a_fresh_folder(tmp_path, monkeypatch):
    """run_bay on a results folder with no policies/ yet (a fresh clone's first seed)."""
    import dataclasses
    import json
    import model
    import train as T
    monkeypatch.setattr(coop, "RESULTS", tmp_path / "coop")
    cfg = T.make_config("smoke")

    def fake_train_run(flags, out, log, claims=()):
        out.mkdir(parents=True)
        net = T.initial_network(cfg, "cpu")
        run_folder.save_atomic(model.policy_state(net, dataclasses.asdict(cfg), {}), out / "policy.pt")
        return out

    monkeypatch.setattr(coop, "train_run", fake_train_run)
    monkeypatch.setattr(coop, "ROOT", tmp_path)
    coop.run_bay("none", 3)
    result = json.loads((tmp_path / "coop" / "bay" / "none_s3.json").read_text())
    assert result["flags"][-len(coop.BAY):] == coop.BAY and len(result["test"]["bay"]["solved"]) == 200
    assert (tmp_path / "coop" / "bay" / "policies" / "none_s3.pt").is_file()


def test_the_mixture_comparison_runs_the_stated_budget(monkeypatch):
    """coop.run trains on the whole mixture for coop.MIXTURE's 6000 updates (mixture.md, stated
    after the seventh pilot): its flags come after RECIPE's 1500, so they are the ones used."""
    seen = []

    def fake_train_run(flags, out, log, claims=()):
        seen.append(flags)
        raise RuntimeError("stop here")

    monkeypatch.setattr(coop, "train_run", fake_train_run)
    with pytest.raises(RuntimeError, match="stop here"):
        coop.run("max0.1675", 0)
    flags = seen[0]
    last = len(flags) - 1 - flags[::-1].index("--updates")
    assert flags[last + 1] == "6000" and "testsets/coop/train" in flags
    every = len(flags) - 1 - flags[::-1].index("--eval-every")
    assert flags[every + 1] == "1000"
    assert flags[-2:] == ["--seed", "0"] and "max" in flags


def test_exploring_success_reads_the_early_rows_only(tmp_path, monkeypatch):
    """coop.exploring_success (docs/experiments/door.md): the mean of the log's `success`
    rows up to update 200, rows where no episode ended (nan) left out."""
    monkeypatch.setattr(coop, "RESULTS", tmp_path)
    (tmp_path / "door" / "logs").mkdir(parents=True)
    (tmp_path / "door" / "logs" / "none_s0.csv").write_text(
        "update,success\n25,0.5\n50,nan\n200,1.0\n225,0.0\n")
    assert coop.exploring_success("door", "none", 0) == 0.75
    assert coop.exploring_success("door", "none", 0, upto=25) == 0.5
    (tmp_path / "door" / "logs" / "none_s1.csv").write_text("update,success\n25,nan\n")
    assert np.isnan(coop.exploring_success("door", "none", 1))


def test_the_mixture_table_pairs_seeds_and_says_when_it_is_read(tmp_path, monkeypatch, capsys):
    """coop.table on the stored seed 0 of none and max0.1675, each copied as a second seed
    with one test episode of max0.1675 flipped to solved: per-seed rows in coop.csv, the
    paired difference in coop_paired.csv, and the note that mixture.md reads it at ten seeds."""
    import json
    import shutil
    monkeypatch.setattr(coop, "RESULTS", tmp_path / "coop")
    (tmp_path / "coop" / "logs").mkdir(parents=True)
    shutil.copy(coop.ROOT / "results" / "coop" / "references_test.json", tmp_path / "coop")
    for arm in ("none", "max0.1675"):
        result = json.loads((coop.ROOT / "results" / "coop" / f"{arm}_s0.json").read_text())
        for seed in (0, 1):
            if arm == "max0.1675" and seed == 1:
                at = result["test"]["bay"]["solved"].index(0)
                result["test"]["bay"]["solved"][at] = 1
            (tmp_path / "coop" / f"{arm}_s{seed}.json").write_text(json.dumps(result))
            shutil.copy(coop.ROOT / "results" / "coop" / "logs" / f"{arm}_s0.csv",
                        tmp_path / "coop" / "logs" / f"{arm}_s{seed}.csv")
    coop.table()
    out = capsys.readouterr().out
    assert "reads it once 10 seeds of max0.1675 and none are in (2 so far)" in out
    per_seed = out[out.index("| seed | `none` | `average0.1675`"):].splitlines()
    assert per_seed[2].startswith("| 0 | 22.4 (0.0 / 0.0) | – | – | 25.5 (0.0 / 0.0) | – | ")
    assert len(per_seed) == 4                                       # seeds 0 and 1, nothing else
    rows = list(csv.DictReader((tmp_path / "coop.csv").read_text().splitlines()))
    assert [(r["arm"], r["seed"]) for r in rows] == [("none", "0"), ("none", "1"),
                                                     ("max0.1675", "0"), ("max0.1675", "1")]
    assert rows[1]["minutes"] == rows[0]["minutes"] != ""          # seed 1's log is seed 0's
    paired = {r["measure"]: r for r in
              csv.DictReader((tmp_path / "coop_paired.csv").read_text().splitlines())}
    n = len(result["test"]["bay"]["solved"])
    gap = float(rows[2]["mean_success"]) - float(rows[0]["mean_success"])
    assert float(paired["mean_success"]["mean_diff"]) == pytest.approx(gap + 1 / n / 14)
    assert float(paired["bay_success"]["mean_diff"]) == pytest.approx(1 / n / 2)  # seed 0: 0 - 0
    assert float(paired["mean_success"]["p"]) == 0.5                # 2 seeds: 1 of 4 patterns, twice
    stored = {arm: json.loads((coop.ROOT / "results" / "coop" / f"{arm}_s0.json").read_text())
              for arm in ("none", "max0.1675")}
    cross = 100 * (np.mean(stored["max0.1675"]["test"]["cross"]["solved"])
                   - np.mean(stored["none"]["test"]["cross"]["solved"]))
    row = next(x for x in out[out.index("per map, paired"):].splitlines()
               if x.startswith("| max0.1675 | 2 | "))
    assert row.split(" | ")[5] == f"{cross:+.1f} [{cross:+.1f}, {cross:+.1f}]"  # same both seeds


def test_the_rule_reads_the_primary_interval_as_stated():
    assert coop.verdict(0.001, 0.05) == "CoRS helps"
    assert coop.verdict(-0.05, -0.001) == "CoRS hurts"
    assert coop.verdict(-0.01, 0.05) == "no difference this design can detect"
    assert coop.verdict(0.0, 0.05) == "no difference this design can detect"   # must lie above 0


def test_the_mixture_table_reads_the_primary_pair_at_ten_and_checks_fresh_runs(
        tmp_path, monkeypatch, capsys):
    """Copies of stored seed 0 of none and max0.1675 (max0.1675's seed k < 9 with k more bay
    episodes solved): not read with nine paired seeds (a tenth of none alone does not count),
    read under the rule with ten, the difference by hand; a fresh result equal to its test
    split agrees within the binomial half-width, one that solves nothing does not."""
    import json
    import shutil
    monkeypatch.setattr(coop, "RESULTS", tmp_path / "coop")
    (tmp_path / "coop" / "logs").mkdir(parents=True)
    shutil.copy(coop.ROOT / "results" / "coop" / "references_test.json", tmp_path / "coop")
    stored = {arm: json.loads((coop.ROOT / "results" / "coop" / f"{arm}_s0.json").read_text())
              for arm in ("none", "max0.1675")}

    def write(arm, seed, result):
        (tmp_path / "coop" / f"{arm}_s{seed}.json").write_text(json.dumps(result))
        shutil.copy(coop.ROOT / "results" / "coop" / "logs" / f"{arm}_s0.csv",
                    tmp_path / "coop" / "logs" / f"{arm}_s{seed}.csv")

    for seed in range(9):
        for arm, result in stored.items():
            result = json.loads(json.dumps(result))
            if arm == "max0.1675":
                solved = result["test"]["bay"]["solved"]
                for at in [i for i, ok in enumerate(solved) if not ok][:seed]:
                    solved[at] = 1
            write(arm, seed, result)
    write("none", 9, stored["none"])
    none = stored["none"]["test"]
    (tmp_path / "coop" / "none_s0_fresh.json").write_text(json.dumps(dict(
        arm="none", seed=0, instances_seed=4, in_train={n: 1 for n in none}, fresh=none)))
    nothing = {n: dict(r, solved=[0] * len(r["solved"])) for n, r in none.items()}
    (tmp_path / "coop" / "none_s1_fresh.json").write_text(json.dumps(dict(
        arm="none", seed=1, instances_seed=4, in_train={n: 0 for n in none}, fresh=nothing)))
    coop.table()
    out = capsys.readouterr().out
    assert "9 of the 10 paired seeds it is read at are in; not read yet" in out
    rates = np.array([np.mean(r["solved"]) for r in none.values()])
    half = 1.96 * np.sqrt(2 * (rates * (1 - rates) / 200).sum()) / 7    # stratified, two samples
    assert f"| none | 0 | 22.4 % | 22.4 % (4) | +0.0 ± {100 * half:.1f} | yes | 7 of 1400 |" in out
    half = 1.96 * np.sqrt((rates * (1 - rates) / 200).sum()) / 7       # the fresh sample: p = 0
    assert (f"| none | 1 | 22.4 % | 0.0 % (4) | {-100 * rates.mean():+.1f} ± {100 * half:.1f} | "
            "no | 0 of 1400 |") in out
    write("max0.1675", 9, stored["max0.1675"])                         # the tenth pair: read
    coop.table()
    out = capsys.readouterr().out
    n = len(none["bay"]["solved"])
    base = np.mean([np.mean(r["solved"]) for r in stored["max0.1675"]["test"].values()]) \
        - rates.mean()
    line = next(x for x in out.splitlines() if x.startswith("primary comparison"))
    # seed k < 9 solves k more of bay's n episodes (k / n / 7 on the seven-map mean), seed 9 none
    assert line.startswith(f"primary comparison (max0.1675 - none, seeds 0,1,2,3,4,5,6,7,8,9): "
                           f"{100 * (base + sum(range(9)) / 10 / n / 7):+.1f} points")
    assert line.endswith("**CoRS helps** (mixture.md's rule)")   # every difference >= the stored one > 0


def test_in_train_counts_grid_starts_and_goals_together():
    maps, starts, goals = E.load_instances(coop_maps.split_path("train", "rand8"))
    assert coop.in_train("rand8", maps[:5], starts[:5], goals[:5]) == 5
    other = np.roll(maps[:5], 1, axis=0)           # the same agents on another instance's grid
    assert coop.in_train("rand8", other, starts[:5], goals[:5]) == 0


def test_stored_fresh_results_give_section_8_1s_numbers():
    """docs/experiments/first_rung.md: the last policies on the 500 fresh instances (seed 4242)."""
    import csv
    with open(small_iql.ROOT / "results" / "small_iql_fresh.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["instance_seed"] == "4242"]
    share = {}
    for r in rows:
        assert r["instances"] == "500"
        share.setdefault(r["run"], {})[int(r["seed"])] = float(r["success"])
    for name, mean, at_95 in (("wide-decay", 0.940, 1), ("wide-eps3", 0.931, 1),
                              ("wider-gamma95-long", 0.958, 5), ("wide-h256", 0.970, 5)):
        got = [share[name][k] for k in range(6)]
        assert round(sum(got) / 6, 3) == mean and sum(p >= 0.95 for p in got) == at_95, name


def test_stored_confirmation_meets_the_first_rung_by_its_stated_rule():
    """docs/experiments/first_rung.md's confirmation: wide-h256 seeds 6-11 on the 500 instances of
    seed 5151, at least five of six last policies at 95 % or more (stated before the runs)."""
    import csv
    with open(small_iql.ROOT / "results" / "small_iql_fresh.csv") as f:
        got = {int(r["seed"]): float(r["success"]) for r in csv.DictReader(f)
               if r["run"] == "wide-h256" and r["instance_seed"] == "5151"
               and r["instances"] == "500"}
    confirmation = [got[k] for k in range(6, 12)]
    assert sum(p >= 0.95 for p in confirmation) == 5
    assert (min(confirmation), max(confirmation)) == (0.908, 0.978)
    assert min(got[k] for k in range(6)) == 0.95      # seeds 0-5 on the same instances


@pytest.mark.parametrize("name", ["/tmp/elsewhere", "../pilot", "../../../x", "a/b", ".hidden",
                                  "", "-x", "a" * 65, "bay..6"])
def test_a_name_that_would_be_a_path_is_refused_before_any_work(name, monkeypatch):
    """issue 41, names are names: --name becomes part of runs/ and results/ file names."""
    calls = []
    monkeypatch.setattr(coop, "train_run", lambda *a, **k: calls.append(a))
    with pytest.raises(ValueError, match="plain name|needs a value"):
        coop.main(["pilot", "none", "--seeds", "100", "--name", name])
    assert calls == []


def test_a_finished_result_is_replaced_only_when_told(monkeypatch, tmp_path, capsys):
    """issue 41: a run, a pilot or a fresh play whose result file is already there refuses
    before any work, with one line; --overwrite lets it go on. The check is train_run's own
    (its log copy and the caller's claims), so every experiment that trains has it."""
    import subprocess
    import sys
    from conftest import ROOT
    from experiments import runner
    monkeypatch.setattr(coop, "RESULTS", tmp_path / "coop")
    (tmp_path / "coop" / "pilots").mkdir(parents=True)
    kept = tmp_path / "coop" / "pilots" / "bay6_none_s100.csv"
    kept.write_text("update,loss\n" + "".join(f"{k},0.1\n" for k in range(48)))
    started = []
    monkeypatch.setattr(runner.run_folder, "clear_run_dir", lambda out: started.append(out))
    with pytest.raises(ValueError, match="bay6_none_s100.csv is already there.*--overwrite"):
        coop.main(["pilot", "none", "--seeds", "100", "--name", "bay6"])
    assert started == [] and len(kept.read_text().splitlines()) == 49
    (tmp_path / "coop" / "bay").mkdir()
    (tmp_path / "coop" / "bay" / "none_s3.json").write_text("{}")
    with pytest.raises(ValueError, match="none_s3.json is already there"):
        coop.main(["bay", "none", "--seeds", "3"])
    with pytest.raises(ValueError, match="none_s3_fresh.json is already there"):
        (tmp_path / "coop" / "bay" / "none_s3_fresh.json").write_text("{}")
        coop.main(["bay-fresh", "none", "--seeds", "3"])
    assert started == []
    monkeypatch.setattr(runner, "OVERWRITE", True)
    for start in ("Popen", "run"):                    # however train_run starts train.py
        monkeypatch.setattr(runner.subprocess, start, lambda *a, **k: (_ for _ in ()).throw(
            RuntimeError("train.py would start here")))
    with pytest.raises(RuntimeError, match="would start here"):
        coop.main(["pilot", "none", "--seeds", "100", "--name", "bay6"])
    assert len(started) == 1
    monkeypatch.undo()
    # and from the command line: one line, exit 1, --overwrite taken by runner.cli
    done = subprocess.run([sys.executable, "-m", "experiments.coop", "pilot", "none", "--seeds",
                           "100", "--name", "../pilot"], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 1 and len(done.stderr.strip().splitlines()) == 1
    assert "plain name" in done.stderr


def test_write_result_refuses_other_content_unless_told(tmp_path, monkeypatch):
    from experiments import runner
    path = tmp_path / "r.json"
    runner.write_result(path, "{}")
    runner.write_result(path, "{}")                              # the same: a no-op
    with pytest.raises(ValueError, match="other content.*--overwrite"):
        runner.write_result(path, '{"a": 1}')
    assert path.read_text() == "{}"
    monkeypatch.setattr(runner, "OVERWRITE", True)
    runner.write_result(path, '{"a": 1}')
    assert path.read_text() == '{"a": 1}'


def test_offline_rows_are_keyed_by_learner_and_run(tmp_path, monkeypatch):
    """issue 41: `small_iql offline OTHER_RUN schedule` once deleted another run's
    `schedule` row; rows are keyed by (learner, run) now."""
    path = tmp_path / "results" / "small_iql_offline.csv"
    path.parent.mkdir()
    fields = ["learner", "changes", "run", "episodes", "solved", "end_success", "seconds", "curve"]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fields)
        w.writeheader()
        w.writerow(dict(learner="schedule", changes="{}", run="runs/small_iql/act64_s0",
                        episodes=1, solved=0, end_success=0.5, seconds=1, curve="50"))
    monkeypatch.setattr(small_iql, "ROOT", tmp_path)
    monkeypatch.setattr(small_iql, "OFFLINE", {"schedule": {}})
    rows = [dict(learner="schedule", changes="{}", run="runs/other_s0", episodes=2, solved=1,
                 end_success=0.9, seconds=1, curve="90")]
    small_iql.merge_offline(rows)
    with open(path) as f:
        assert [(r["learner"], r["run"]) for r in csv.DictReader(f)] == [
            ("schedule", "runs/small_iql/act64_s0"), ("schedule", "runs/other_s0")]


def test_the_dose_curve_reads_only_complete_points(tmp_path, monkeypatch, capsys):
    """coop.bay_dose on synthetic per-seed files: every alpha's seeds 0-4, the mean and its
    t interval clipped to [0, 100] %, and paired rows only where both arms have five seeds."""
    import json
    monkeypatch.setattr(coop, "RESULTS", tmp_path / "coop")
    (tmp_path / "coop" / "bay").mkdir(parents=True)
    shares = {"none": [0, 0, 0, 0, 1] + [0] * 5, "max0.5": [1, 1, 1, 1, 0.5], "max0.9": [0, 1, 1, 1, 1],
              "max0.05": [0, 0]}                                  # two seeds in: not read
    for arm, values in shares.items():
        for seed, share in enumerate(values):
            solved = [1] * int(4 * share) + [0] * (4 - int(4 * share))
            (tmp_path / "coop" / "bay" / f"{arm}_s{seed}.json").write_text(json.dumps(
                dict(arm=arm, seed=seed, test={"bay": dict(solved=solved)})))
    rows = coop.bay_dose(figure=tmp_path / "dose.png")
    out = capsys.readouterr().out
    assert len(rows) == 17 and (tmp_path / "dose.png").is_file()        # seeds 0-4 only
    assert "| 0 | 5 | 0.0 0.0 0.0 0.0 100.0 | 20.0 [0.0, 75.5] | 10.0 [0.0, 32.6] |" in out  # clipped
    assert "| 0.5 | 5 | 100.0 100.0 100.0 100.0 50.0 | 90.0 [62.2, 100.0] |  |" in out  # 5 of 10
    assert "| 0.05 | 2 | 0.0 0.0 | 0.0 [0.0, 0.0] (not read) |" in out
    assert "| max0.5 | none | +70.0 |" in out and "| max0.9 | max0.5 | -10.0 |" in out
    assert "| max0.05 | none |" not in out


def test_the_transfer_split_keeps_the_rules_and_moves_the_corridor():
    """experiments.coop_transfer: 'trained' is the benchmark's own bay and pocket (the same
    grid, the same columns for starts and goals); every other geometry is a corridor no run
    trained on, each instance valid (starts and goals free and distinct) and stored by seed."""
    from experiments import coop_transfer as T
    for name in T.MAPS:
        grid, starts, goals = T.instances(name, "trained", count=50)
        assert (grid == coop_maps.drawn(name)[0]).all()
        _, ref_starts, ref_goals = coop_maps.instances(name, 50, 3)   # the test split's rules
        for k in (0, 1):                                  # the same columns are drawn from
            assert set(starts[:, k, 1]) == set(ref_starts[:, k, 1])
            assert set(goals[:, k, 1]) == set(ref_goals[:, k, 1])
        for geometry in T.GEOMETRIES:
            maps, s, g = T.instances(name, geometry, count=50)
            free = ~maps.astype(bool)
            for m, a, b in zip(free, s, g):
                assert m[tuple(a.T)].all() and m[tuple(b.T)].all()
                assert len({tuple(x) for x in a}) == len({tuple(x) for x in b}) == 2
            stored = E.load_instances(T.path(name, geometry))
            np.testing.assert_array_equal(stored[1][:50], s)
        up, s, g = T.instances(name, "upright", count=5)
        assert up.shape[1:] == (11, 2)
        mirror = T.instances(name, "mirror", count=5)
        np.testing.assert_array_equal(mirror[1][:, :, 1], 10 - T.instances(name, "trained",
                                                                           count=5)[1][:, :, 1])


def test_the_tables_say_where_each_arms_seeds_ran():
    """issue 40: each arm's CPU and precision from its seeds' JSON, and a warning where an
    arm pools float32 and bf16 seeds."""
    results = {"none": {0: {}, 1: {"cpu": "AVX2, native bf16: no", "precision": "float32"}},
               "max0.5": {0: {"cpu": "AVX2", "precision": "float32"},
                          1: {"cpu": "AVX512", "precision": "bf16"}}}
    line = coop.provenance_line(results)
    assert "none: unrecorded (1); AVX2 float32 (1)" in line
    assert "max0.5: AVX2 float32 (1); AVX512 bf16 (1)" in line
    assert "**pools precisions**: max0.5 mix float32 and bf16 seeds" in line
    assert "pools" not in coop.provenance_line({"none": results["none"]})


def test_the_transfer_table_refuses_a_torn_file_and_an_unknown_arm(tmp_path, monkeypatch):
    """From the sweep: a torn results/coop_transfer.csv is named with its row, never read
    nor written back; an unknown arm among known ones is refused, not skipped."""
    from experiments import coop_transfer as T
    good = "map,geometry,arm,seed,instances,success,steps\nbay,trained,none,0,200,0.5,30.1\n"
    monkeypatch.setattr(T, "RESULTS", tmp_path / "coop_transfer.csv")
    (tmp_path / "coop_transfer.csv").write_text(good + "bay,offcentre,max0.5,2,200,1.0,12.\n")
    assert len(T.read_rows()) == 2                       # a whole row with steps 12. is fine
    (tmp_path / "coop_transfer.csv").write_text(good + "bay,offcentre,max0.5,2,20")
    with pytest.raises(ValueError, match="row 3 is not a whole result"):
        T.table()
    with pytest.raises(ValueError, match=r"\['nosucharm'\] is no arm"):
        T.main(["play", "bay", "--arms", "none,nosucharm"])


def test_bay_sym_trains_on_the_eight_orientations_its_rule_states(tmp_path, monkeypatch):
    """experiments.bay_sym (docs/experiments/bay_sym.md): its files are bay's splits in the
    corridor's eight symmetries, byte for byte what `write` makes; its flags are coop's recipe
    with those files and the stated budget; a line it cannot read is refused."""
    import env
    from experiments import bay_sym, coop_maps
    shipped = bay_sym.DATA
    monkeypatch.setattr(bay_sym, "DATA", tmp_path)
    bay_sym.write()
    for split in ("train", "val"):
        names = sorted(p.name for p in (tmp_path / split).iterdir())
        assert names == sorted(f"{o}.npz" for o in bay_sym.ORIENTATIONS)
        base = env.load_instances(coop_maps.split_path(split, "bay"))
        for name in names:
            made, stored = (env.load_instances(d / split / name) for d in (tmp_path, shipped))
            assert all((a == b).all() for a, b in zip(made, stored))
            grid, starts, goals = made
            assert len(grid) == len(base[0]) and sorted(grid.shape[1:]) == [2, 11]
            assert (grid.sum((1, 2)) == base[0].sum((1, 2))).all()        # the same corridor
    monkeypatch.setattr(bay_sym, "DATA", shipped)
    flags = bay_sym.flags("max0.5")
    assert flags[flags.index("--updates", len(coop.RECIPE)) + 1] == "2400"
    assert "testsets/coop/bay_sym/train" in flags and "testsets/coop/bay_sym/val" in flags
    with pytest.raises(ValueError, match="unknown or no arms"):
        bay_sym.main(["run", "near0.5", "--seeds", "0"])
    with pytest.raises(ValueError, match="not a command of experiments.bay_sym"):
        bay_sym.main(["bogus"])


def test_second_start_is_the_bay_recipe_from_another_start():
    """experiments.second_start (docs/experiments/second_start.md): the bay study's flags with
    only --init changed; it refuses to run before its start is there."""
    from experiments import second_start
    from experiments.runner import ROOT
    for arm in second_start.ARMS:
        mine, bay = second_start.flags(arm), coop.RECIPE + coop.ARMS[arm] + coop.alone("bay")
        differ = [k for k, (a, b) in enumerate(zip(mine, bay)) if a != b]
        assert len(mine) == len(bay) and len(differ) == 1
        assert mine[differ[0] - 1] == "--init" and mine[differ[0]] == second_start.START2
    if not (ROOT / second_start.START2).is_file():
        with pytest.raises(ValueError, match="is not there yet"):
            second_start.main(["run", "none", "--seeds", "0"])
    with pytest.raises(ValueError, match="unknown or no arms"):
        second_start.main(["run", "near0.5"])


def fake_seed(folder, arm, seed, test_share, transfer=None):
    """A per-seed JSON like a finished one: 10 test instances, `test_share` of them solved;
    `transfer` {geometry: share}; recorded as an AVX2 float32 run."""
    import json
    folder.mkdir(parents=True, exist_ok=True)
    solved = lambda share: [1] * round(10 * share) + [0] * (10 - round(10 * share))  # noqa: E731
    result = dict(arm=arm, seed=seed, cpu="AVX2", native_bf16=False, torch="2.13.0+cpu",
                  precision="float32", commit="0" * 40, test={"bay": dict(solved=solved(test_share))})
    if transfer is not None:
        result["transfer"] = {g: dict(solved=solved(v), steps=[9] * 10) for g, v in transfer.items()}
    (folder / f"{arm}_s{seed}.json").write_text(json.dumps(result))


def test_bay_sym_table_reads_by_its_rule_only_at_ten_seeds(tmp_path, monkeypatch, capsys):
    """bay_sym.table on synthetic seeds: not read before ten paired seeds; at ten, the
    interval above 0 with the primary endpoint under 80 % of bay's test success reads 'not in
    every orientation alike', above the bar 'every orientation'; intervals clipped and starred;
    bay's stored policies of the same seeds compared on each geometry."""
    from experiments import bay_sym, coop_transfer
    monkeypatch.setattr(coop, "RESULTS", tmp_path / "coop")
    monkeypatch.setattr(bay_sym, "RESULTS", tmp_path / "coop" / "bay_sym")
    monkeypatch.setattr(coop_transfer, "RESULTS", tmp_path / "coop_transfer.csv")
    geometries = coop_transfer.GEOMETRIES
    rows = []
    for seed in range(10):
        fake_seed(tmp_path / "coop" / "bay", "max0.5", seed, 1.0)
        fake_seed(tmp_path / "coop" / "bay", "none", seed, 0.0)
        rows += [dict(map="bay", geometry=g, arm=arm, seed=seed, instances=10, success=0.0,
                      steps=64.0) for g in geometries for arm in bay_sym.ARMS]
    with open(tmp_path / "coop_transfer.csv", "w", newline="") as f:
        w = csv.DictWriter(f, rows[0].keys())
        w.writeheader()
        w.writerows(rows)
    for seed in range(9):
        fake_seed(bay_sym.RESULTS, "none", seed, 0.0, {g: 0.0 for g in geometries})
        fake_seed(bay_sym.RESULTS, "max0.5", seed, 1.0, {g: 0.7 for g in geometries})
    bay_sym.table()
    out = capsys.readouterr().out
    assert "9 of the 10 paired seeds it is read at are in; not read yet" in out
    assert "none: AVX2 float32 (9)" in out
    fake_seed(bay_sym.RESULTS, "none", 9, 0.0, {g: 0.0 for g in geometries})
    fake_seed(bay_sym.RESULTS, "max0.5", 9, 1.0, {g: 0.7 for g in geometries})
    bay_sym.table()
    out = capsys.readouterr().out
    assert "| primary | 0.0 | 70.0 | +70.0 [+70.0, +70.0] p 0.002 |" in out
    assert "**Eq. 5 helps, but not in every orientation alike**" in out      # 70 < 80 % of 100
    assert "| mirror | 0.0 | +0.0 [+0.0, +0.0] p 1.000 | 0.0 | +70.0 [+70.0, +70.0] p 0.002 |" in out
    for seed in range(10):                              # nine seeds solve every orientation
        fake_seed(bay_sym.RESULTS, "max0.5", seed, 1.0, {g: float(seed > 0) for g in geometries})
    bay_sym.table()
    out = capsys.readouterr().out
    assert "| primary | 0.0 | 90.0 | +90.0 [+67.4, +100.0]* p 0.004 |" in out   # clipped, starred
    assert "**Eq. 5's give-way holds in every orientation**" in out           # 90 >= 80 % of 100
    assert "* the t interval clipped to ±100 points" in out


def test_second_start_table_reads_by_its_rule_at_five_seeds(tmp_path, monkeypatch, capsys):
    """second_start.table on synthetic seeds: each arm beside the first start's seeds with
    their paired difference; the primary pair read only with all five seeds in."""
    from experiments import second_start
    monkeypatch.setattr(coop, "RESULTS", tmp_path / "coop")
    monkeypatch.setattr(second_start, "RESULTS", tmp_path / "coop" / "second_start")
    for seed in range(5):
        fake_seed(tmp_path / "coop" / "bay", "none", seed, 0.0)
        fake_seed(tmp_path / "coop" / "bay", "max0.5", seed, 1.0)
    for seed in range(4):
        fake_seed(second_start.RESULTS, "none", seed, 0.1 * seed)
        fake_seed(second_start.RESULTS, "max0.5", seed, 1.0)
    second_start.table()
    out = capsys.readouterr().out
    assert "4 of the 5 paired seeds it is read at are in; not read yet" in out
    assert "| none | second | 4 | 0.0 10.0 20.0 30.0 | 15.0 % | +15.0 [" in out
    assert "| none | first | 5 | 0.0 0.0 0.0 0.0 0.0 | 0.0 % |  |" in out
    fake_seed(second_start.RESULTS, "none", 4, 0.4)
    fake_seed(second_start.RESULTS, "max0.5", 4, 1.0)
    second_start.table()
    out = capsys.readouterr().out
    assert ("second start, max0.5 - none, seeds 0-4): +80.0 points [+60.4, +99.6], "
            "sign-flip p 0.062: **carries to a second start**") in out
