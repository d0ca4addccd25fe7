"""train.py and evaluate.py run end to end in small settings (whether they
*learn* is shown by the README's results, not by a test)."""
import dataclasses
import json
import signal
import subprocess
import sys
import numpy as np
import pytest
import torch

import env as E
import evaluate
import model
import planners
import run_folder
import train as T
from conftest import ROOT, wait_for_state


def tiny(**kw):
    return T.make_config("smoke", **{"updates": 8, "log_every": 2, "checkpoint_every": 4, **kw})


def test_smoke_preset_runs_from_the_command_line(tmp_path):
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "train.py", "--preset", "smoke", "--out", str(out),
                           "--no-progress"], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    assert "done: 40 updates" in done.stdout
    for name in ("config.json", "log.csv", "curves.png", "checkpoint.pt", "policy.pt"):
        assert (out / name).is_file(), name
    log = run_folder.read_log(out / "log.csv")
    assert log["update"].tolist() == [10, 20, 30, 40]
    assert np.isfinite(log["loss"]).all()


def test_same_seed_same_first_updates(tmp_path):
    a = T.train(tiny(), out=tmp_path / "a", progress=False, echo=lambda s: None)
    b = T.train(tiny(), out=tmp_path / "b", progress=False, echo=lambda s: None)
    c = T.train(tiny(seed=1), out=tmp_path / "c", progress=False, echo=lambda s: None)
    la, lb, lc = (run_folder.read_log(r["out"] / "log.csv")["loss"] for r in (a, b, c))
    np.testing.assert_array_equal(la, lb)
    assert not np.array_equal(la, lc)


def test_resume_after_a_kill(tmp_path):
    out = tmp_path / "run"
    # 10^6 updates: the kill always lands mid-run, however fast the machine; the resume
    # then asks for 10 more than the checkpoint holds (a run may be cut to any length >= it).
    cmd = [sys.executable, "train.py", "--preset", "smoke", "--updates", "1000000",
           "--checkpoint-every", "10", "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    wait_for_state(lambda: (out / "checkpoint.pt").exists(), proc, "its first checkpoint")
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    saved = model.load_checkpoint(out / "checkpoint.pt")["learner"]["updates"]
    assert saved >= 10 and saved % 10 == 0
    done = subprocess.run([sys.executable, "train.py", "--resume", str(out), "--updates",
                           str(saved + 10), "--no-progress"],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"resumed {out} at update {saved}" in done.stdout
    assert model.load_checkpoint(out / "checkpoint.pt")["learner"]["updates"] == saved + 10
    updates = run_folder.read_log(out / "log.csv")["update"]
    assert updates[-1] == saved + 10 and (np.diff(updates) > 0).all()


def test_bad_checkpoints_give_clear_errors(tmp_path):
    run = T.train(tiny(updates=2), out=tmp_path / "run", progress=False, echo=lambda s: None)
    out = run["out"]
    good = (out / "checkpoint.pt").read_bytes()
    (out / "checkpoint.pt").write_bytes(good[: len(good) // 3])
    with pytest.raises(ValueError, match="corrupted"):
        T.resume(out, progress=False)
    torch.save({"format": "something else"}, out / "checkpoint.pt")
    with pytest.raises(ValueError, match="not a cors-checkpoint"):
        T.resume(out, progress=False)
    (out / "checkpoint.pt").write_bytes(good)
    cfg = json.loads((out / "config.json").read_text())
    (out / "config.json").write_text(json.dumps({**cfg, "channels": 99}))
    with pytest.raises(ValueError, match="channels"):
        T.resume(out, progress=False)
    with pytest.raises(FileNotFoundError):
        T.resume(tmp_path / "nowhere", progress=False)
    with pytest.raises(ValueError, match="not a torch checkpoint"):
        model.load_policy(tmp_path / "run" / "log.csv")


def test_n_step_targets():
    r = np.array([[-0.07], [-0.07], [3.0]], dtype=np.float32)
    ret, boot, m = T.n_step_targets(r, terminated=True, n_step=2, gamma=0.5)
    np.testing.assert_allclose(ret[:, 0], [-0.07 - 0.035, -0.07 + 1.5, 3.0])
    np.testing.assert_allclose(boot, [0.25, 0.0, 0.0])          # no bootstrap past the goal
    assert m.tolist() == [2, 2, 1]
    _, boot, _ = T.n_step_targets(r, terminated=False, n_step=2, gamma=0.5)
    np.testing.assert_allclose(boot, [0.25, 0.25, 0.5])         # truncated: bootstrap


def test_return_to_go_is_the_discounted_sum_to_the_end():
    r = np.array([[-0.07, 0.0], [-0.07, -0.5], [3.0, 3.0]], dtype=np.float32)
    g = T.return_to_go(r, gamma=0.5)
    np.testing.assert_allclose(g[:, 0], [-0.07 - 0.035 + 0.75, -0.07 + 1.5, 3.0], rtol=1e-6)
    np.testing.assert_allclose(g[:, 1], [-0.25 + 0.75, -0.5 + 1.5, 3.0], rtol=1e-6)


def test_mc_bound_raises_targets_only_of_terminated_episodes(tmp_path):
    """--mc-bound: y = max(n-step target, return-to-go) on steps of episodes that reached
    their goals; truncated episodes carry no bound; without the flag nothing changes."""
    cfg = tiny(updates=4, checkpoint_every=2, log_every=2, eval_every=0, mc_bound=True)
    run = T.train(cfg, out=tmp_path / "run", progress=False, echo=lambda s: None)
    state = T.load_checkpoint(run["out"] / "checkpoint.pt")
    replay = T.Replay(cfg)
    replay.load_state_dict(state["replay"])
    ends = [e.bootstrap[-1] == 0 for e in replay.episodes]
    assert any(ends) and not all(ends)
    for e, ended in zip(replay.episodes, ends):
        assert (e.floor is not None) == ended
    learner = T.Learner(cfg, T.initial_network(cfg, "cpu", init=False), "cpu")
    learner.load_state_dict(state["learner"])
    _, _, batch = replay.sample(np.random.default_rng(0), cfg.batch_size)
    y = learner.td(batch)[2]
    plain = T.Learner(dataclasses.replace(cfg, mc_bound=False), learner.net, "cpu")
    plain.target.load_state_dict(learner.target.state_dict())
    y0 = plain.td(dict(batch, floor=np.full_like(batch["floor"], -np.inf)))[2]
    floor = torch.from_numpy(batch["floor"][cfg.burn_in:cfg.burn_in + cfg.seq_len])
    torch.testing.assert_close(y, torch.maximum(y0, floor))
    assert (y > y0).any()


def test_ema_validates_and_saves_the_average_and_leaves_training_alone(tmp_path):
    """--ema: after each update the average moves (1 - ema) of the way to the online weights;
    policy.pt and validation hold the average; losses, Q and episodes are those of the plain run."""
    cfg = tiny(updates=1, checkpoint_every=1, log_every=1, eval_every=1, val_agents=(1,),
               val_size=10, val_instances=2, ema=0.9)
    run = T.train(cfg, out=tmp_path / "ema", progress=False, echo=lambda s: None)["out"]
    torch.manual_seed(cfg.seed)                       # train()'s fresh weights
    start = T.initial_network(cfg, "cpu").state_dict()
    online = T.load_checkpoint(run / "checkpoint.pt")["learner"]["net"]
    saved, _ = model.load_policy(run / "policy.pt")
    for k, w in saved.state_dict().items():
        torch.testing.assert_close(w, 0.9 * start[k] + 0.1 * online[k], msg=k)
    assert not torch.equal(saved.advantage.weight, online["advantage.weight"])
    plain = T.train(dataclasses.replace(cfg, ema=0.0, updates=3), out=tmp_path / "plain",
                    progress=False, echo=lambda s: None)["out"]
    averaged = T.train(dataclasses.replace(cfg, updates=3), out=tmp_path / "averaged",
                       progress=False, echo=lambda s: None)["out"]
    a, b = run_folder.read_log(plain / "log.csv"), run_folder.read_log(averaged / "log.csv")
    for k in ("loss", "q", "episodes", "env_steps"):
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    from_checkpoint, _ = model.load_policy(run / "checkpoint.pt")
    assert torch.equal(from_checkpoint.advantage.weight, saved.advantage.weight)
    with pytest.raises(ValueError, match="ema"):
        T.make_config("smoke", ema=1.0).check()


def test_curriculum_unlocks_neighbours():
    cfg = T.make_config("smoke", unlock_window=4, max_agents=3, max_size=15)
    cur = T.Curriculum(cfg)
    for ok in (True, True, True, False):
        assert cur.record((1, 10), ok) == []                  # 3/4 < 0.9
    new = []
    for _ in range(4):
        new += cur.record((1, 10), True)
    assert new == [(2, 10), (1, 15)]
    for _ in range(4):
        cur.record((1, 15), True)
    assert (1, 20) not in cur.unlocked and (2, 15) in cur.unlocked   # capped at 15


def test_no_curriculum_is_a_fixed_mixture():
    cfg = T.make_config("smoke", curriculum=False, start_agents=2, max_agents=3,
                        start_size=10, max_size=20)
    cur = T.Curriculum(cfg)
    assert cur.unlocked == [(2, 10), (2, 15), (2, 20), (3, 10), (3, 15), (3, 20)]
    for _ in range(cfg.unlock_window):
        assert cur.record((3, 20), True) == []
    crowds = T.Curriculum(dataclasses.replace(cfg, crowd_agents=(8, 12)))
    assert crowds.unlocked == cur.unlocked + [(8, 20), (12, 20)]     # on the largest map only
    for bad in (dict(crowd_agents=(3,), curriculum=False), dict(crowd_agents=(8,))):
        with pytest.raises(ValueError, match="--crowd-agents"):
            T.make_config("smoke", max_agents=3, **bad)


def test_first_bit_picks_the_lowest_approved_action():
    bits = np.array([0b00001, 0b10100, 0b11000], np.uint8)
    assert planners.first_bit(bits).tolist() == [0, 2, 3]


def test_epsilons_follow_dhc():
    eps = T.epsilons(16)
    assert eps[0] == pytest.approx(0.4) and eps[-1] == pytest.approx(0.4 ** 8)
    c = T.Config()
    assert (T.epsilons(16, c.epsilon_base, c.epsilon_alpha) == eps).all()   # the defaults are DHC's
    assert T.epsilons(16, 0.4, 3)[-1] == pytest.approx(0.4 ** 4)
    assert (T.epsilons(4, 0.2, 0) == 0.2).all()
    with pytest.raises(ValueError, match="--epsilon-base must be in"):
        T.Config(epsilon_base=0.0).check()


def test_cli_rejects_bad_flags():
    done = subprocess.run([sys.executable, "train.py", "--term", "exact"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode != 0 and "--term must be one of" in done.stderr


# ---------------------------------------------------------------- evaluate

def test_greedy_follower_actions():
    env = E.GridEnv(np.zeros((3, 3), bool), [[1, 1], [0, 0]], [[1, 1], [2, 2]])
    assert planners.greedy_actions(env.observe()).tolist() == [0, 2]   # on goal: stay; down first


def test_evaluate_greedy_and_checkpoint(tmp_path):
    path = E.testset_path(40, 4)
    row = evaluate.evaluate_file(path, "greedy", limit=5)
    assert row["instances"] == 5 and 0 <= row["success"] <= 1
    assert row["lower_bound"] <= row["average_steps"] <= 256
    run = T.train(tiny(updates=2), out=tmp_path / "run", progress=False, echo=lambda s: None)
    net, cfg = model.load_policy(run["out"] / "policy.pt")
    row = evaluate.evaluate_file(path, net, limit=3, max_steps=20)
    assert row["instances"] == 3 and row["max_steps"] == 20 and row["average_steps"] <= 20


def test_evaluate_cli(tmp_path):
    out = tmp_path / "r.json"
    done = subprocess.run([sys.executable, "evaluate.py", "--policy", "greedy", "--limit", "4",
                           "--instances", str(E.testset_path(40, 8)), "--json", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "40x40_8agents.npz" in done.stdout
    assert json.loads(out.read_text())["results"][0]["instances"] == 4
    done = subprocess.run([sys.executable, "evaluate.py", "--checkpoint", str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode != 0 and "error:" in done.stderr


def test_solved_instance_stops_early():
    grid = np.zeros((1, 3), np.uint8)[None]
    result = evaluate.run_instances(grid, np.array([[[0, 0]]]), np.array([[[0, 2]]]),
                                    "greedy", max_steps=10)
    assert result.steps.tolist() == [2] and result.solved.tolist() == [True]


def test_collate_offsets_beyond_int8():
    # comm indices are stored as int8; a batch wider than 127 agents must still work
    cfg = T.make_config("smoke", batch_size=200)
    replay = T.Replay(cfg)
    rng = np.random.default_rng(0)
    L, n = 12, 10
    for _ in range(30):
        obs = rng.random((L + 1, n, 6, 9, 9)) < 0.3
        ret, boot, hor = T.n_step_targets(np.zeros((L, n), np.float32), False, 2, 0.99)
        replay.add(T.Episode(
            obs=np.packbits(obs.reshape(L + 1, n, -1), axis=-1),
            hidden=np.zeros((L + 1, n, cfg.hidden), np.float16),
            comm=np.stack([T.comm_neighbours(rng.integers(0, 4, (n, 2))) for _ in range(L + 1)]
                          ).astype(np.int8),
            actions=np.zeros((L, n), np.int8), returns=ret, bootstrap=boot, horizon=hor,
            view_shape=(6, 9, 9)))
    idx, weight, b = replay.sample(rng, 200)
    assert b["obs"].shape[1] == b["agents"].sum() >= 200
    assert b["comm"].max() >= 128 and b["comm"].max() < b["obs"].shape[1]
    cols = np.cumsum(np.r_[0, b["agents"]])
    for a, z in zip(cols[:-1], cols[1:]):                     # nobody listens across chunks
        block = b["comm"][:, a:z]
        assert ((block == -1) | ((block >= a) & (block < z))).all()


# ---------------------------------------------------------------- prior and validation

def test_margin_loss_asks_the_approved_moves_to_lead():
    q = torch.tensor([[0.0, 1.0, 0.5, 0.0, 0.0],
                      [0.0, 1.0, 0.5, 0.0, 0.0],
                      [0.0, 1.0, 0.5, 0.0, 0.0]])
    approved = torch.tensor([0b00010, 0b00100, 0], dtype=torch.uint8)   # up; down; no label
    loss = T.margin_loss(q, approved, margin=0.8)
    # up leads by 0.5 < 0.8: 0.3 short; down trails up by 0.5: 0.5 + 0.8; unlabelled: 0
    np.testing.assert_allclose(loss.numpy(), [0.3, 1.3, 0.0], atol=1e-6)
    both = torch.tensor([0b00110], dtype=torch.uint8)                    # up or down
    assert T.margin_loss(q[:1], both, 0.8).item() == 0.0            # up leads the rest by 1.0
    q[0, 3] = 0.9                                                      # left: 0.9 + 0.8 - 1.0
    assert T.margin_loss(q[:1], both, 0.8).item() == pytest.approx(0.7)


def test_greedy_mask_marks_every_shortening_move():
    env = E.GridEnv(np.zeros((3, 3), bool), [[1, 1], [0, 0]], [[1, 1], [2, 2]])
    # agent 0 on its goal: stay (bit 0); agent 1: down or right (bits 2 and 4)
    assert planners.greedy_mask(env.observe()).tolist() == [0b00001, 0b10100]


def test_pibt_moves_never_collide_and_clear_a_corridor():
    rng = np.random.default_rng(3)
    for _ in range(20):
        env = E.GridEnv.random(12, 8, 0.25, seed=rng)
        planner = planners.PIBT(env)
        for _ in range(40):
            _, _, done, _, info = env.step(planner())
            assert not info["collided"].any()
            if done:
                break
    # agent 0 must pass agent 1, which sits on its goal in a dead-end corridor
    grid = np.ones((3, 4), bool)
    grid[1, :] = False
    grid[0, 0] = grid[2, 0] = False
    env = E.GridEnv(grid, [[1, 3], [1, 1]], [[1, 0], [1, 1]], max_steps=20)
    planner = planners.PIBT(env)
    while not env.done:
        env.step(planner())
    assert (env.positions == env.goals).all()


def test_training_logs_a_validation_curve(tmp_path):
    cfg = tiny(updates=8, eval_every=4, val_agents=(1, 2), val_size=10, val_instances=3,
               prior="pibt")
    run = T.train(cfg, out=tmp_path / "run", progress=False, echo=lambda s: None)
    log = run_folder.read_log(run["out"] / "log.csv")
    assert log["update"].tolist() == [2, 4, 6, 8]
    for n in (1, 2):
        ok = np.isfinite(log[f"val{n}_success"])
        assert ok.tolist() == [False, True, False, True]
        assert ((0 <= log[f"val{n}_success"][ok]) & (log[f"val{n}_success"][ok] <= 1)).all()
        assert (log[f"val{n}_steps"][ok] <= 256).all()
    assert (log["prior_loss"] > 0).all()
    assert (run["out"] / "curves.png").is_file()
    # the same instances every time, and not the test sets'
    a, b = evaluate.Validation(cfg), evaluate.Validation(cfg)
    np.testing.assert_array_equal(a.sets[2][0], b.sets[2][0])
    test_maps = E.generate_instances(10, 2, 3, E.TESTSET_DENSITY, E.TESTSET_SEED)[0]
    assert not np.array_equal(a.sets[2][0], test_maps)


@pytest.mark.parametrize("options", [{}, dict(expert_ties="random", actor_escape=2),
                                     dict(ema=0.9)],
                         ids=["cpu options", "random ties and the stall escape",
                              "the averaged weights"])
def test_kill_and_resume_reproduce_the_uninterrupted_run(tmp_path, monkeypatch, options):
    cfg = tiny(updates=8, checkpoint_every=4, eval_every=4, val_agents=(1,), val_size=10,
               val_instances=2, prior="pibt", demo_envs=1, **options)
    whole = T.train(cfg, out=tmp_path / "whole", progress=False, echo=lambda s: None)["out"]

    real_update = T.Learner.update

    def killed_after_the_checkpoint(self, *args):
        if self.updates == 5:
            raise KeyboardInterrupt("killed")
        return real_update(self, *args)

    monkeypatch.setattr(T.Learner, "update", killed_after_the_checkpoint)
    with pytest.raises(KeyboardInterrupt):
        T.train(cfg, out=tmp_path / "cut", progress=False, echo=lambda s: None)
    monkeypatch.setattr(T.Learner, "update", real_update)
    T.resume(tmp_path / "cut", progress=False, echo=lambda s: None)
    a, b = run_folder.read_log(whole / "log.csv"), run_folder.read_log(tmp_path / "cut" / "log.csv")
    timing = {"wall_s", "updates_per_s", "env_steps_per_s", "val_s"}
    assert a.keys() == b.keys() and a["update"].tolist() == [2, 4, 6, 8]
    for k in sorted(set(a) - timing):
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    saved = [model.load_policy(d / "policy.pt")[0].state_dict() for d in (whole, tmp_path / "cut")]
    for k, w in saved[0].items():             # with --ema: the average, restored on resume
        assert torch.equal(w, saved[1][k]), k


# ---------------------------------------------------------------- issue 9 pieces

def test_init_starts_from_a_policys_weights(tmp_path):
    a = T.train(tiny(updates=2), out=tmp_path / "a", progress=False, echo=lambda s: None)
    net_a, _ = model.load_policy(a["out"] / "policy.pt")
    cfg = tiny(updates=0, seed=5, init=str(a["out"] / "policy.pt"))
    b = T.train(cfg, out=tmp_path / "b", progress=False, echo=lambda s: None)
    net_b, _ = model.load_policy(b["out"] / "policy.pt")
    for (k, x), y in zip(net_a.state_dict().items(), net_b.state_dict().values()):
        assert torch.equal(x, y), k
    fresh = T.train(tiny(updates=0, seed=5), out=tmp_path / "c", progress=False,
                    echo=lambda s: None)
    net_c, _ = model.load_policy(fresh["out"] / "policy.pt")
    assert not torch.equal(net_c.advantage.weight, net_a.advantage.weight)
    wider = tiny(updates=0, channels=16, init=str(a["out"] / "policy.pt"))
    with pytest.raises(ValueError, match="--init .* differs"):
        T.train(wider, out=tmp_path / "d", progress=False, echo=lambda s: None)


def test_evaluation_keeps_every_instance_and_the_team_return():
    path = E.testset_path(40, 4)
    row = evaluate.evaluate_file(path, "greedy", limit=6)
    assert len(row["steps"]) == len(row["solved"]) == 6
    assert np.mean(row["steps"]) == pytest.approx(row["average_steps"])
    assert np.mean(row["solved"]) == pytest.approx(row["success"])
    assert row["success"] <= row["arrived"] <= 1            # every agent of a solved one arrived
    # two agents, one step from their goals: the finishing step pays each 3 (Table I)
    grid = np.zeros((1, 2, 2), np.uint8)
    envs = evaluate.make_envs(grid, np.array([[[0, 0], [1, 1]]]), np.array([[[0, 1], [1, 0]]]), 5)
    result = evaluate.run_envs(envs, "greedy", record=True)
    assert result.steps.tolist() == [1] and result.team_return.tolist() == pytest.approx([6.0])
    assert result.arrived.tolist() == [1.0]
    assert [t[0].tolist() for t in result.positions] == [[[0, 0], [1, 1]], [[0, 1], [1, 0]]]
    assert [a.tolist() for a in result.actions] == [[[4, 3]]]      # right, left


def test_evaluation_noise_is_seeded_and_off_by_default():
    maps, starts, goals = E.load_instances(E.testset_path(40, 4))

    def actions(**kw):
        envs = evaluate.make_envs(maps[:3], starts[:3], goals[:3], 30)
        return np.stack(evaluate.run_envs(envs, "greedy", record=True, **kw).actions)

    greedy = actions()
    assert np.array_equal(actions(epsilon=0.0, seed=3), greedy)
    assert np.array_equal(actions(epsilon=0.5, seed=3), actions(epsilon=0.5, seed=3))
    assert not np.array_equal(actions(epsilon=0.5, seed=3), greedy)


def test_gif_of_one_instance_under_two_policies(tmp_path):
    out = tmp_path / "a.gif"
    done = subprocess.run([sys.executable, "evaluate.py", "--gif", str(out), "--policy", "greedy",
                           "--versus", "pibt", "--random", "10", "2", "--index", "1"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    from PIL import Image
    with Image.open(out) as im:
        assert im.n_frames >= 2 and im.size[0] > im.size[1]      # two panels side by side
    bad = subprocess.run([sys.executable, "evaluate.py", "--gif", str(out), "--policy", "greedy",
                          "--random", "10", "2", "--index", "500"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "--index 500" in bad.stderr
    bad = subprocess.run([sys.executable, "evaluate.py", "--versus", "pibt"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "--versus goes with --gif" in bad.stderr


def test_a_gif_of_a_big_map_has_readable_cells(tmp_path, monkeypatch):
    """At least 14 pixels a cell of the drawn map (80 dpi gave a 40x40 map 8), two panels;
    by default only the rows and columns the agents use are drawn (evaluate.crop_box)."""
    import evaluate
    from PIL import Image
    maps, starts, goals = E.generate_instances(40, 4, 1, 0.2, seed=0)
    real = evaluate.readable_dpi
    for crop in (True, False):
        seen = []
        monkeypatch.setattr(evaluate, "readable_dpi",
                            lambda fig, ax, shape: seen.append((fig, ax, shape,
                                                                real(fig, ax, shape)))
                            or seen[-1][3])
        frames = evaluate.animate(maps[0], starts[0], goals[0], {"a": "greedy", "b": "pibt"},
                                  tmp_path / "big.gif", max_steps=2, crop=crop)
        (fig, ax, shape, dpi), = seen
        assert (shape == (40, 40)) != crop
        fig.set_dpi(dpi)
        box = ax.get_window_extent()                   # pixels, as the last frame was drawn
        assert min(box.width / shape[1], box.height / shape[0]) >= 14
        with Image.open(tmp_path / "big.gif") as im:
            assert im.n_frames == frames and im.size[0] > im.size[1]


# ---------------------------------------------------------------- issue 17 pieces

def test_random_ties_are_seeded_and_change_only_tied_choices():
    maps, starts, goals = E.load_instances(E.testset_path(40, 16))
    env = E.GridEnv(maps[0], starts[0], goals[0])
    obs = env.observe()
    bits = planners.greedy_mask(obs)
    draws = [planners.greedy_actions(obs, np.random.default_rng(s)) for s in (0, 0, 1)]
    assert np.array_equal(draws[0], draws[1])                        # same seed, same moves
    for d in draws:                                                  # always an approved move
        assert ((bits >> d) & 1).all()
    single = (bits & (bits - 1)) == 0                                # one approved move: no tie
    assert np.array_equal(draws[2][single], planners.first_bit(bits)[single])
    a = planners.PIBT(E.GridEnv(maps[0], starts[0], goals[0]), np.random.default_rng(3))()
    b = planners.PIBT(E.GridEnv(maps[0], starts[0], goals[0]), np.random.default_rng(3))()
    assert np.array_equal(a, b)


def test_stall_escape_moves_a_blocked_agent_and_is_off_by_default():
    # agent 1 sits on its goal between agent 0 and agent 0's goal: the greedy
    # follower pushes into it forever; the escape's random moves take it round
    grid = np.zeros((1, 3, 3), bool)
    starts, goals = np.array([[[0, 0], [0, 1]]]), np.array([[[0, 2], [0, 1]]])
    envs = lambda: evaluate.make_envs(grid, starts, goals, 60)  # noqa: E731
    assert not evaluate.run_envs(envs(), "greedy").solved[0]
    assert not evaluate.run_envs(envs(), "greedy", random_ties=True, seed=0).solved[0]
    freed = [evaluate.run_envs(envs(), "greedy", escape=3, random_ties=True, seed=s)
             for s in (0, 0, 1, 2, 3)]
    assert freed[0].steps.tolist() == freed[1].steps.tolist()       # seeded
    assert sum(f.solved[0] for f in freed) >= 2


def test_pibt_equals_marks_its_move_and_every_move_as_short():
    env = E.GridEnv(np.zeros((3, 3), bool), [[1, 1]], [[0, 0]])     # up and left both shorten
    planner = planners.PIBT(env)
    move = planner()
    assert move.tolist() == [1]                                     # action order: up first
    assert planner.equals(move).tolist() == [0b01010]               # up and left
    env = E.GridEnv(np.zeros((3, 3), bool), [[0, 0]], [[0, 0]])     # on its goal: stay only
    planner = planners.PIBT(env)
    assert planner.equals(planner()).tolist() == [0b00001]


def test_acting_beside_the_learner_gives_the_same_run(tmp_path):
    # the second thread changes when acting happens, never what it sees
    cfg = tiny(updates=6, prior="pibt", demo_envs=1)
    runs = [T.train(dataclasses.replace(cfg, overlap=o), out=tmp_path / str(o), progress=False,
                    echo=lambda s: None)["out"] for o in (True, False)]
    a, b = (run_folder.read_log(r / "log.csv") for r in runs)
    for k in sorted(set(a) - {"wall_s", "updates_per_s", "env_steps_per_s", "val_s"}):
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    wa, wb = (model.load_policy(r / "policy.pt")[0].state_dict() for r in runs)
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


def test_no_burn_in_trains(tmp_path):
    cfg = tiny(updates=2, burn_in=0, eval_every=0)
    assert T.train(cfg, out=tmp_path, progress=False, echo=lambda s: None)["updates"] == 2


def test_an_instances_draws_do_not_depend_on_its_neighbours():
    # the stall escape and epsilon draw from one stream per instance: instance k's
    # result is the same alone, in a batch, or after other instances (--limit)
    maps, starts, goals = E.generate_instances(12, 6, 6, 0.3, seed=5)
    envs = lambda lo, hi: evaluate.make_envs(maps[lo:hi], starts[lo:hi], goals[lo:hi], 40)  # noqa
    for kw in (dict(escape=2), dict(epsilon=0.2)):
        whole = evaluate.run_envs(envs(0, 6), "greedy", seed=3, **kw)
        part = evaluate.run_envs(envs(0, 3), "greedy", seed=3, **kw)
        assert whole.steps[:3].tolist() == part.steps[:3].tolist(), kw
        other = evaluate.run_envs(envs(0, 6), "greedy", seed=4, **kw)
        assert whole.steps.tolist() != other.steps.tolist(), kw


def _pool(tmp_path):
    """Two tiny instance files: a corridor (2 agents) and a random 6x6 map (2 agents)."""
    from experiments import coop_maps
    folder = tmp_path / "pool"
    folder.mkdir()
    E.save_instances(folder / "bay.npz", *coop_maps.instances("bay", 6, 1))
    E.save_instances(folder / "small.npz", *E.generate_instances(6, 2, 6, 0.2, 5))
    return folder


def test_training_on_instance_files_is_paired_across_rewards(tmp_path):
    """--train-files: the settings are the files; validation on --val-files gives one curve
    per file; two arms of one seed draw the same instances in the same order."""
    pool = _pool(tmp_path)
    kw = dict(updates=4, eval_every=4, log_every=2, checkpoint_every=4, curriculum=False,
              train_files=str(pool), val_files=str(pool), episode_steps=16)
    drawn = {}
    for term in ("none", "max"):
        cfg = tiny(term=term, **kw)
        run = T.train(cfg, out=tmp_path / term, progress=False, echo=lambda s: None)
        log = run_folder.read_log(run["out"] / "log.csv")
        assert sorted(run_folder.validation_agents(log)) == ["bay", "small"]
        assert np.isfinite(log["valbay_success"][-1]) and np.isfinite(log["valsmall_steps"][-1])
        assert set(run["curriculum"]) == {(2, "bay"), (2, "small")}
        actors = T.Actors(cfg, T.Network(cfg.model_config()), T.Curriculum(cfg),
                          np.random.default_rng(0), T.training_pool(pool))
        drawn[term] = [(s["env"].env.starts.tolist(), s["env"].env.goals.tolist())
                       for s in actors.slots]
    assert drawn["none"] == drawn["max"]
    assert len({str(d) for d in drawn["none"]}) > 1


def test_instance_files_are_checked_before_training(tmp_path):
    pool = _pool(tmp_path)
    maps, starts, goals = E.load_instances(pool / "small.npz")
    starts[3, 1] = starts[3, 0]                       # two agents on one start
    E.save_instances(pool / "small.npz", maps, starts, goals)
    with pytest.raises(ValueError, match=r"--train-files: small: instance 3: agents 0 and 1 share the start"):
        T.train(tiny(curriculum=False, train_files=str(pool)), out=tmp_path / "r",
                progress=False, echo=lambda s: None)
    with pytest.raises(ValueError, match="needs --no-curriculum"):
        tiny(train_files=str(pool))
    with pytest.raises(FileNotFoundError, match="no such instance file or folder"):
        T.train(tiny(curriculum=False, train_files=str(tmp_path / "nothing")),
                out=tmp_path / "r2", progress=False, echo=lambda s: None)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no .npz instance files"):
        evaluate.Validation(tiny(curriculum=False, val_files=str(tmp_path / "empty")))


def test_validation_on_files_names_its_curves_by_file(tmp_path):
    folder = tmp_path / "val"
    folder.mkdir()
    instances = E.generate_instances(6, 2, 3, 0.2, 5)
    E.save_instances(folder / "40x40_4agents.npz", *instances)      # a test set's kind of name
    val = evaluate.Validation(tiny(curriculum=False, val_files=str(folder), val_steps=16))
    assert list(val.sets) == ["40x40_4agents"] and val.envs["40x40_4agents"][0].max_steps == 16
    assert run_folder.validation_agents(val.columns()) == ["40x40_4agents"]
    E.save_instances(folder / "12.npz", *instances)
    with pytest.raises(ValueError, match="'12' cannot name a log column"):
        evaluate.Validation(tiny(curriculum=False, val_files=str(folder)))


def test_double_q_equals_the_plain_max_while_the_target_is_the_network(tmp_path):
    """Right after a target copy the online network's argmax is the target's own: the two
    targets agree; after an update they may differ."""
    cfg = tiny(updates=6, checkpoint_every=2, log_every=2, eval_every=0)
    run = T.train(cfg, out=tmp_path / "run", progress=False, echo=lambda s: None)
    state = T.load_checkpoint(run["out"] / "checkpoint.pt")
    targets = {}
    for double in (False, True):
        c = tiny(double_q=double)
        net = T.initial_network(c, "cpu", init=False)
        learner = T.Learner(c, net, "cpu")
        learner.load_state_dict(state["learner"])
        learner.target.load_state_dict(net.state_dict())
        replay = T.Replay(c)
        replay.load_state_dict(state["replay"])
        _, _, batch = replay.sample(np.random.default_rng(3), c.batch_size)
        targets[double] = learner.td(batch)[2]
    torch.testing.assert_close(targets[True], targets[False])


def test_a_file_mixture_never_unlocks_and_resumes_only_on_its_own_files(tmp_path):
    pool = _pool(tmp_path)
    cfg = tiny(curriculum=False, train_files=str(pool), updates=4, checkpoint_every=2,
               log_every=2, eval_every=0, episode_steps=16)
    curriculum = T.Curriculum(cfg, T.training_pool(pool))
    for _ in range(cfg.unlock_window):                # a file at 100 %: nothing to unlock
        assert curriculum.record((2, "bay"), True) == []
    run = T.train(cfg, out=tmp_path / "run", progress=False, echo=lambda s: None)
    maps, starts, goals = E.load_instances(pool / "bay.npz")
    E.save_instances(pool / "bay.npz", maps[::-1], starts[::-1], goals[::-1])
    with pytest.raises(ValueError, match="the files differ from those the checkpoint"):
        T.resume(run["out"], updates=6, progress=False, echo=lambda s: None)


def test_the_gif_crops_to_where_the_agents_go():
    """evaluate.crop_box: the rows and columns the agents visit and their goals, two cells
    wider, at least 12 a side, inside the map (issue 39: a readable --gif of a 40x40 map)."""
    traces = [[np.array([[5, 5], [6, 7]]), np.array([[5, 6], [7, 7]])]]
    assert evaluate.crop_box((40, 40), traces, np.array([[8, 9], [5, 5]])) == (1, 12, 2, 13)
    assert evaluate.crop_box((10, 10), [[np.array([[0, 0]])]], np.array([[1, 1]])) == (0, 9, 0, 9)
    r0, r1, c0, c1 = evaluate.crop_box((40, 40), [[np.array([[0, 39]])]], np.array([[1, 38]]))
    assert (r0, c1) == (0, 39) and r1 - r0 == c1 - c0 == 11          # pushed inside the map
