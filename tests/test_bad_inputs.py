"""Every bad input is a one-line error naming the problem, not a traceback or
a silently wrong result; no file runs code when loaded (issue 11)."""
import copy
import dataclasses
import io
import os
import pickle
import json
import re
import shutil
import zipfile

import numpy as np
import pytest
import torch

import config
import cors as C
import env as E
import evaluate
import model
import run_folder
import train as T

GRID = np.zeros((4, 4), bool)
GRID[0, 3] = True


def env2(**kwargs):
    return E.GridEnv(GRID, [[0, 0], [1, 1]], [[2, 2], [3, 3]], **kwargs)


NO_INSTANCES = (np.zeros((0, 4, 4)), np.zeros((0, 1, 2), int), np.zeros((0, 1, 2), int))

API = [  # (id, call, message)
    ("ragged map", lambda: E.GridEnv([[0, 0], [0]], [[0, 0]], [[1, 0]]), "rectangular"),
    ("obs_radius 1.5", lambda: env2(obs_radius=1.5), "obs_radius must be an integer >= 0"),
    ("max_steps nan", lambda: env2(max_steps=float("nan")), "max_steps must be an integer >= 1"),
    ("max_steps '10'", lambda: env2(max_steps="10"), "max_steps must be an integer >= 1"),
    ("Rewards nan", lambda: E.Rewards(collision=float("nan")),
     "Rewards.collision must be a finite number"),
    ("Rewards inf", lambda: E.Rewards(finish=float("inf")), "Rewards.finish"),
    ("step off grid", lambda: E.step_positions(GRID, [[0, 0], [9, 9]], [0, 0]),
     r"positions\[1\] = \(9, 9\) is off the \(4, 4\) grid"),
    ("step on obstacle", lambda: E.step_positions(GRID, [[0, 3], [1, 1]], [0, 0]),
     r"positions\[0\] = \(0, 3\) is on an obstacle"),
    ("step duplicate", lambda: E.step_positions(GRID, [[1, 1], [1, 1]], [0, 0]),
     r"agents 0 and 1 share the position \(1, 1\)"),
    ("step float", lambda: E.step_positions(GRID, [[0.5, 0], [1, 1]], [0, 0]), "integer"),
    ("step batch duplicate",
     lambda: E.step_positions(GRID, [[[0, 0], [1, 1]], [[2, 2], [2, 2]]], [[0, 0], [0, 0]]),
     "in problem 1"),
    ("distance goal -1", lambda: E.distance_maps(GRID, [[-1, -1]]), r"\(-1, -1\) is off"),
    ("distance goal 9", lambda: E.distance_maps(GRID, [[9, 9]]), r"\(9, 9\) is off"),
    ("text goal without start", lambda: E.GridEnv.from_text("0.a\n..b"), "'b' has no start"),
    ("text agent twice", lambda: E.GridEnv.from_text("0.a\n0.."), "'0' is drawn twice"),
    ("shape alpha 2", lambda: C.shape([1.0], [0.0], 2), r"alpha must be a number in \[0, 1\]"),
    ("shape alpha nan", lambda: C.shape([1.0], [0.0], float("nan")), "alpha must be"),
    ("shape lengths", lambda: C.shape([1.0, 2.0], [0.0], 0.5), "differ in shape"),
    ("average lengths", lambda: C.average_term([[1.0, 2, 3]], [[0, 0], [1, 1]], 2),
     "3 agents' rewards but 2 positions"),
    ("pair agent 0.5", lambda: C.pair_rewards(env2(), 0.5, 1), "i = 0.5 is not an agent index"),
    ("pair same agent", lambda: C.pair_rewards(env2(), 1, 1), "two different agents"),
    ("spread agent 5", lambda: C.term_spread(env2(), 5, 0), "agent = 5 is not an agent index"),
    ("neighbours 1-D", lambda: C.neighbours([1, 2, 3]), r"positions must be \(n, 2\)"),
    *[(f"max radius {r}", lambda r=r: C.max_neighbour_term(env2(), [0, 0], r),
       "radius must be an integer >= 0") for r in (-1, 2.5, None)],
    ("ShapedEnv radius -1", lambda: C.ShapedEnv(env2(), radius=-1), "radius must be"),
    ("ShapedEnv alpha nan", lambda: C.ShapedEnv(env2(), alpha=float("nan")), "alpha must be"),
    ("evaluate limit 0", lambda: evaluate.evaluate_file(E.testset_path(40, 4), "greedy", limit=0),
     "limit must be"),
    ("evaluate no instances",
     lambda: evaluate.evaluate_file("none.npz", "greedy", instances=NO_INSTANCES), "no instances"),
]


@pytest.mark.parametrize("call, message", [c[1:] for c in API], ids=[c[0] for c in API])
def test_api_refuses(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_grid_env_copies_the_map():
    grid = np.zeros((3, 3), bool)
    env = E.GridEnv(grid, [[0, 0]], [[2, 2]])
    grid[1, :] = True
    assert not env.obstacles.any()


def test_shaped_env_copies_and_pickles():
    shaped = C.ShapedEnv(env2())
    for clone in (copy.deepcopy(shaped), pickle.loads(pickle.dumps(shaped))):
        np.testing.assert_array_equal(clone.step([4, 2])[1], C.ShapedEnv(env2()).step([4, 2])[1])
        assert clone.num_agents == 2


def test_every_numeric_config_field_has_a_rule():
    unruled = [f.name for f in dataclasses.fields(T.Config)
               if f.type in (int, float, tuple) and f.metadata["rule"] is config.ANY]
    assert unruled == []


# ---------------------------------------------------------------- files

class RunsCode:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return exec, (f"open({self.marker!r}, 'w').write('ran')",)


def npz_bytes(**entries) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in entries.items():
            z.writestr(name + ".npy", data)
    return buf.getvalue()


def npy_claiming(shape) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "|u1", "fortran_order": False,
                                               "shape": shape})
    return buf.getvalue() + bytes(1000)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("files")
    run = T.train(T.make_config("smoke", updates=2, log_every=2, threads=1), out=d / "run",
                  progress=False, echo=lambda s: None)["out"]
    maps, starts, goals = E.generate_instances(8, 2, 3, 0.2, seed=0)
    starts[1, 0] = np.argwhere(maps[1])[0]
    np.savez(d / "bad_instance.npz", maps=maps, starts=starts, goals=goals)
    np.savez(d / "empty.npz", maps=maps[:0], starts=starts[:0], goals=goals[:0])
    ok = npy_claiming((3, 8, 8))
    (d / "huge.npz").write_bytes(npz_bytes(maps=npy_claiming((200, 1000, 1000)),
                                           starts=ok, goals=ok))
    (d / "random.npz").write_bytes(np.random.default_rng(0).bytes(1024))
    torch.save({"format": model.POLICY_FORMAT, "model": {}}, d / "no_config.pt")
    crafted = {"format": model.CHECKPOINT_FORMAT, "config": {}, "x": RunsCode(d / "MARKER")}
    torch.save({**crafted, "format": model.POLICY_FORMAT}, d / "crafted.pt")
    (d / "crafted_run").mkdir()
    shutil.copy(run / "config.json", d / "crafted_run")
    torch.save(crafted, d / "crafted_run" / "checkpoint.pt")
    (d / "old_run").mkdir()
    (d / "old_run" / "log.csv").write_text("update\n")
    return d


def cli(main, argv, capsys) -> tuple:
    """Runs main(argv), which must exit with an error: (its one line, stdout)."""
    with pytest.raises(SystemExit) as done:
        main(argv)
    code, (out, err) = done.value.code, capsys.readouterr()
    assert code not in (0, None)
    line = code if isinstance(code, str) else err.strip().splitlines()[-1]
    assert "Traceback" not in err and "\n" not in line
    return line, out


TEST_SET = str(E.testset_path(40, 4))
EVALUATE = [  # (argv, message); {d} is the files fixture's folder
    ("--limit 0", "--limit: must be an integer >= 1, got '0'"),
    ("--limit -1", "--limit: must be an integer >= 1, got '-1'"),
    ("--random 40 0", "--random: must be an integer >= 1, got '0'"),
    ("--random 0 4", "--random: must be an integer >= 1, got '0'"),
    ("--random 3 100", "100 agents need 200 cells"),
    ("--threads 0", "--threads: must be an integer >= 1"),
    ("--policy greedy --json {d}/missing/out.json", "its folder .*missing does not exist"),
    ("--checkpoint {d}/no_config.pt", "no_config.pt lacks the entry 'config'"),
    ("--checkpoint {d}/crafted.pt", "crafted.pt is refused: it asks to load exec"),
    ("--policy greedy --instances {d}/bad_instance.npz",
     r"bad_instance.npz: instance 1: starts\[0\] = \(\d+, \d+\) is on an obstacle"),
    ("--policy greedy --instances {d}/empty.npz", "empty.npz: holds no instances"),
    ("--policy greedy --instances {d}/huge.npz", "'maps' is unreadable .*claims shape "
     r"\(200, 1000, 1000\) .* but it holds \d+ bytes"),
    ("--policy greedy --instances {d}/random.npz", "random.npz: .*not a zip archive"),
]
TRAIN = [(f"--{flag}", f"--{flag.split()[0]} must be {wanted}") for flag, wanted in [
    ("n-step 0", ">= 1"), ("grad-clip -1", "> 0"), ("gamma 2", r"in \(0, 1\]"),
    ("hidden 0", ">= 1"), ("unlock-window 0", ">= 1"), ("target-every 0", ">= 1"),
    ("log-every 0", ">= 1"), ("checkpoint-every 0", ">= 1"), ("burn-in -1", ">= 0"),
    ("channels 0", ">= 1"), ("seq-len 0", ">= 1"), ("learning-starts 0", ">= 1"),
    ("alpha nan", "a finite number"), ("lr nan", "a finite number"),
    ("device foo", "cpu, cuda, cuda:N or auto"), ("threads 0", ">= 1"),
    ("unlock-success 0", r"in \(0, 1\]"), ("prio-beta 2", r"in \[0, 1\]"),
    ("density 0.7", "< 0"), ("lr-milestones 0.6,0.2", "non-decreasing fractions"),
]] + [
    ("--learning-starts 30000 --buffer-agent-steps 20000", "training would never start"),
    ("--resume {d}/run --preset cpu", r"only --updates may change \(got --preset\)"),
    ("--resume {d}/run --out {d}/x", r"\(got --out\)"),
    ("--out {d}/old_run", "old_run already holds a run .*log.csv.*--resume"),
    ("--resume {d}/crafted_run", "checkpoint.pt is refused: it asks to load exec"),
    ("--no-curriculum --train-files {d}/bad_instance.npz --max-agents 4 --density 0.2",
     r"fixes the maps and agent counts; it does not go with --max-agents, --density"),
]


@pytest.mark.parametrize("main, argv, message",
                         [(evaluate.main, *c) for c in EVALUATE] + [(T.main, *c) for c in TRAIN],
                         ids=[f"{m}: {c[0]}" for m, cases in (("evaluate", EVALUATE),
                                                             ("train", TRAIN)) for c in cases])
def test_cli_refuses(main, argv, message, files, capsys):
    line, out = cli(main, argv.format(d=files).split(), capsys)
    assert re.search(message, line), line
    assert out == ""                                      # refused before any work
    assert not (files / "MARKER").exists()


def test_numeric_numpy_contents_load(files, tmp_path):
    arrays = [np.zeros(3, dt) for dt in (np.uint8, np.int8, np.int16, np.int64, np.float16,
                                         np.float32, np.float64, bool)]
    state = model.load_checkpoint(files / "run" / "checkpoint.pt")
    torch.save({**state, "arrays": arrays, "scalar": np.float64(2.5),
                "rng": np.random.default_rng(0).bit_generator.state}, tmp_path / "c.pt")
    state = model.load_checkpoint(tmp_path / "c.pt")
    assert [a.dtype for a in state["arrays"]] == [a.dtype for a in arrays]
    assert state["scalar"] == 2.5


def test_evaluate_takes_a_checkpoint(files, capsys):
    evaluate.main(["--checkpoint", str(files / "run" / "checkpoint.pt"), "--instances", TEST_SET,
                   "--limit", "2", "--max-steps", "5", "--threads", "1"])
    assert "40x40_4agents.npz" in capsys.readouterr().out


def test_resume_drops_a_torn_log_row(files, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(files / "run", run)
    with open(run / "log.csv", "a") as f:
        f.write("4,51")                                     # killed mid-row
    T.resume(run, updates=3, progress=False, echo=lambda s: None)
    assert run_folder.read_log(run / "log.csv")["update"].tolist() == [2, 3]


@pytest.mark.parametrize("error", [RuntimeError("PytorchStreamWriter failed writing file"),
                                   PermissionError(13, "Permission denied")])
def test_failed_checkpoint_write(files, tmp_path, monkeypatch, capsys, error):
    path = tmp_path / "checkpoint.pt"
    shutil.copy(files / "run" / "checkpoint.pt", path)
    before = path.read_bytes()

    def fail(obj, f):
        open(f, "wb").write(b"partial")
        raise error
    monkeypatch.setattr(T.torch, "save", fail)
    with pytest.raises(OSError, match=f"cannot write {path}"):
        run_folder.save_atomic({"x": 1}, path)
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == [path.name]
    line, _ = cli(T.main, ["--preset", "smoke", "--updates", "1", "--threads", "1", "--no-progress",
                        "--out", str(tmp_path / "new")], capsys)
    assert line.startswith(f"error: cannot write {tmp_path / 'new'}")
    assert not list((tmp_path / "new").glob("*.tmp*"))


# ---------------------------------------------------------------- issue 19

class RunsSystem:
    """A payload through os.system (torch: "unsupported GLOBAL posix.system")."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        import os
        return os.system, (f"touch {self.marker}",)


def lying_bomb() -> bytes:
    """A deflated npy whose zip entry declares the 200 MB its header claims,
    while the archive holds a few hundred bytes: a deflate bomb."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name in ("maps", "starts", "goals"):
            z.writestr(name + ".npy", npy_claiming((200, 1000, 1000)))
    data = bytearray(buf.getvalue())
    size = (200 * 1000 * 1000 + 128).to_bytes(4, "little")
    with zipfile.ZipFile(io.BytesIO(bytes(data))) as z:
        infos = z.infolist()
    for info in infos:                                   # the local header's uncompressed size
        data[info.header_offset + 22:info.header_offset + 26] = size
    central = data.find(b"PK\x01\x02")
    while central >= 0:                                  # ... and the central directory's
        data[central + 24:central + 28] = size
        central = data.find(b"PK\x01\x02", central + 4)
    return bytes(data)


@pytest.fixture(scope="module")
def bad(files, tmp_path_factory):
    import os
    d = tmp_path_factory.mktemp("bad")
    marker = d / "MARKER"
    torch.save({"format": model.POLICY_FORMAT, "x": RunsSystem(marker)}, d / "system.pt")
    (d / "raw.pkl").write_bytes(pickle.dumps({"x": RunsSystem(marker)}))
    (d / "exec.pt").write_bytes((files / "crafted.pt").read_bytes())
    for name in ("system.pt", "raw.pkl", "exec.pt"):
        (d / f"run_{name}").mkdir()
        shutil.copy(files / "run" / "config.json", d / f"run_{name}")
        shutil.copy(d / name, d / f"run_{name}" / "checkpoint.pt")
    good = model.load_checkpoint(files / "run" / "checkpoint.pt")
    for entry in ("learner", "config", "numpy_rng", "torch_rng", "replay", "actors", "counters"):
        (d / f"no_{entry}").mkdir()
        shutil.copy(files / "run" / "config.json", d / f"no_{entry}")
        torch.save({k: v for k, v in good.items() if k != entry},
                   d / f"no_{entry}" / "checkpoint.pt")
    for name, change in [("bad_rng", dict(numpy_rng={"bit_generator": "PCG64", "state": 3})),
                         ("bad_episode", dict(replay={**good["replay"], "episodes": [{"x": 1}]}))]:
        (d / name).mkdir()
        shutil.copy(files / "run" / "config.json", d / name)
        torch.save({**good, **change}, d / name / "checkpoint.pt")
    policy = torch.load(files / "run" / "policy.pt", weights_only=True)
    nan = {k: v.clone() for k, v in policy["model"].items()}
    next(iter(nan.values()))[...] = float("nan")
    torch.save({**policy, "model": nan}, d / "nan.pt")
    torch.save({**policy, "config": {**policy["config"], "alpha": "0.5"}}, d / "alpha.pt")
    torch.save({**policy, "config": {**policy["config"], "term": 3}}, d / "term.pt")
    torch.save({**policy, "model_config": {**policy["model_config"], "channels": 10 ** 6}},
               d / "wide.pt")
    wider = T.initial_network(T.make_config("smoke", channels=4), "cpu")
    torch.save(model.policy_state(wider, dataclasses.asdict(T.make_config("smoke", channels=4)),
                                  {}), d / "other_width.pt")
    (d / "bomb.npz").write_bytes(lying_bomb())
    maps, starts, goals = E.generate_instances(8, 2, 3, 0.2, seed=0)
    np.savez(d / "complex.npz", maps=maps.astype(complex), starts=starts, goals=goals)
    np.savez(d / "many.npz", maps=np.zeros((10_001, 4, 4), np.uint8),
             starts=np.zeros((10_001, 1, 2), np.int16), goals=np.zeros((10_001, 1, 2), np.int16))
    os.mkfifo(d / "fifo")
    (d / "only_policy").mkdir()
    shutil.copy(files / "run" / "policy.pt", d / "only_policy")
    (d / "killed").mkdir()                          # killed before its first checkpoint
    shutil.copy(files / "run" / "config.json", d / "killed")
    shutil.copy(files / "run" / "log.csv", d / "killed")
    shutil.copy(TEST_SET, d / "set.npz")
    (d / "results.json").write_text('{"old": 1}')
    return d


PAYLOAD = "is refused: it asks to load"
EVALUATE_19 = [
    *[(f"--checkpoint {{b}}/{n}", f"{n} {PAYLOAD}") for n in ("system.pt", "raw.pkl", "exec.pt")],
    ("--checkpoint {b}/system.pt", "posix.system"),
    ("--checkpoint {b}/nan.pt", "non-finite values"),
    ("--checkpoint {b}/alpha.pt", r"alpha must be a number in \[0, 1\], got '0.5'"),
    ("--checkpoint {b}/term.pt", "term must be one of"),
    ("--checkpoint {b}/wide.pt", "--channels must be <= 1024"),
    ("--checkpoint {b}/fifo", "fifo: is not a regular file"),
    ("--policy greedy --instances {b}/bomb.npz", r"claims shape \(200, 1000, 1000\)"),
    ("--policy greedy --instances {b}/complex.npz", "complex128 is not boolean, integer or real"),
    ("--policy greedy --instances {b}/many.npz", "over this project's limits"),
    ("--policy greedy --instances {b}/fifo", "fifo: not a regular file"),
    ("--policy greedy --instances {b}/set.npz --json {b}/set.npz", "own inputs"),
    ("--policy greedy --json {b}/nope/", "is a folder"),
    ("--policy greedy --json {b}", "is a folder"),
    ("--policy greedy --gif {b}/x.png", "must end in .gif"),
    ("--random 100000 1", "--random: must be <= 4096"),
    ("--random 2000 1", "at most 1024 for SIZE"),
    ("--random 40 5000", "--random: must be <= 4096"),
    ("--threads 100000", "--threads: must be <="),
]
TRAIN_19 = [
    *[(f"--resume {{b}}/run_{n}", f"checkpoint.pt {PAYLOAD}") for n in ("system.pt", "raw.pkl",
                                                                       "exec.pt")],
    *[(f"--init {{b}}/{n} --preset smoke --out {{b}}/new", f"{n} {PAYLOAD}")
      for n in ("system.pt", "raw.pkl", "exec.pt")],
    *[(f"--resume {{b}}/no_{e}", f"lacks the entry '{e}'")
      for e in ("learner", "config", "numpy_rng", "torch_rng", "replay", "actors", "counters")],
    ("--resume {b}/bad_rng", "random state is malformed"),
    ("--resume {b}/bad_episode", "malformed entry"),
    ("--resume {b}/killed", "no checkpoint.pt .*start it afresh with train.py --out"),
    ("--resume {b}/fifo", "not a run folder"),
    ("--out {b}/only_policy", "only_policy already holds a run .*policy.pt"),
    ("--out {b}/run_exec.pt", "already holds a run .*config.json, checkpoint.pt"),
    ("--init {b}/nan.pt --preset smoke --out {b}/new", "non-finite values"),
    ("--init {b}/other_width.pt --preset smoke --out {b}/new", "differs from this run's"),
    ("--init {b}/missing.pt --preset smoke --out {b}/new", "no such file"),
    ("--init {b}/alpha.pt --preset smoke --out {b}/new", "--alpha must be a finite number"),
    ("--preset smoke --val-agents 60 --out {b}/new", "--val-agents 60: 60 agents need 120"),
    ("--preset smoke --max-agents 60 --out {b}/new", "--max-agents 60: 60 agents need 120"),
    ("--preset smoke --seed 18446744073709551616 --out {b}/new", "--seed must be <="),
    *[(f"--preset smoke --{flag} --out {{b}}/new", f"--{flag.split()[0]} must be <=")
      for flag in ("threads 100000", "channels 100000", "hidden 1000000", "batch-size 1000000000",
                   "val-size 5000", "max-size 5000")],
]
if not torch.cuda.is_available():
    TRAIN_19.append(("--preset smoke --device cuda --out {b}/new", "sees no CUDA device"))


@pytest.mark.parametrize("main, argv, message",
                         [(evaluate.main, *c) for c in EVALUATE_19]
                         + [(T.main, *c) for c in TRAIN_19],
                         ids=[f"{m}: {c[0]}" for m, cases in (("evaluate", EVALUATE_19),
                                                             ("train", TRAIN_19)) for c in cases])
def test_cli_refuses_19(main, argv, message, bad, capsys):
    before = sorted(p.name for p in bad.iterdir())
    line, out = cli(main, argv.format(b=bad).split(), capsys)
    assert re.search(message, line), line
    assert "weights_only" not in line and "will likely succeed" not in line
    assert out == ""
    assert not (bad / "MARKER").exists()
    assert sorted(p.name for p in bad.iterdir()) == before      # nothing made, nothing left
    assert (bad / "results.json").read_text() == '{"old": 1}'


def test_empty_names_refused(bad, capsys, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    for argv, message in [(["--out", ""], "--out '' must name a folder"),
                          (["--resume", ""], "--resume '' is not a run folder")]:
        line, out = cli(T.main, ["--preset", "smoke", *argv] if argv[0] == "--out" else argv,
                        capsys)
        assert re.search(message, line), line
    assert list(tmp_path.iterdir()) == []


def test_json_is_written_atomically(bad, tmp_path, monkeypatch, capsys):
    out = tmp_path / "r.json"
    out.write_text('{"old": 1}')

    def fail(self, text):
        open(self, "w").write(text[:10])
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(model.Path, "write_text", fail)
    line, _ = cli(evaluate.main, ["--policy", "greedy", "--instances", TEST_SET, "--limit", "1",
                                  "--max-steps", "2", "--json", str(out), "--overwrite"], capsys)
    assert "cannot write" in line and "No space left" in line
    assert out.read_text() == '{"old": 1}' and [p.name for p in tmp_path.iterdir()] == ["r.json"]


def test_killed_before_first_checkpoint_starts_afresh(bad, tmp_path, capsys):
    run = tmp_path / "killed"
    shutil.copytree(bad / "killed", run)
    T.main(["--preset", "smoke", "--updates", "2", "--log-every", "2", "--threads", "1",
            "--no-progress", "--out", str(run)])
    assert "starting it afresh" in capsys.readouterr().out
    assert (run / "checkpoint.pt").is_file() and not (run / ".lock").exists()
    assert run_folder.read_log(run / "log.csv")["update"].tolist() == [2]


def test_refused_resume_keeps_config(bad):
    run = bad / "bad_episode"
    before = (run / "config.json").read_bytes()
    with pytest.raises(ValueError, match="malformed entry"):
        T.resume(run, updates=50, progress=False, echo=lambda s: None)
    assert (run / "config.json").read_bytes() == before


def test_non_finite_loss_stops_training(tmp_path, monkeypatch):
    monkeypatch.setattr(T.F, "huber_loss", lambda q, y, reduction: q * float("nan"))
    with pytest.raises(ValueError, match=r"^update 1: the loss is nan \(try a smaller --lr\)$"):
        T.train(T.make_config("smoke", updates=2, log_every=2, threads=1, eval_every=0),
                out=tmp_path / "run", progress=False, echo=lambda s: None)
    assert not (tmp_path / "run" / "checkpoint.pt").exists()


def test_resume_with_more_updates_moves_the_milestones(files, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(files / "run", run)
    cfg = T.Config.from_dict(__import__("json").loads((run / "config.json").read_text()))
    T.resume(run, updates=10, progress=False, echo=lambda s: None)
    state = model.load_checkpoint(run / "checkpoint.pt")
    sched = state["learner"]["sched"]
    assert sorted(sched["milestones"].elements()) == [int(f * 10) for f in cfg.lr_milestones]
    passed = sum(int(f * 10) <= 10 for f in cfg.lr_milestones)
    assert state["learner"]["opt"]["param_groups"][0]["lr"] == pytest.approx(
        cfg.lr * 0.5 ** passed)


def test_a_run_folder_in_use_is_refused(files, tmp_path):
    import os
    import subprocess
    run = tmp_path / "run"
    shutil.copytree(files / "run", run)
    (run / ".lock").write_text(str(os.getpid()))          # a live process holds it
    with pytest.raises(ValueError, match="in use by another process"):
        T.resume(run, updates=3, progress=False, echo=lambda s: None)
    assert run_folder.read_log(run / "log.csv")["update"].tolist() == [2]
    dead = subprocess.Popen(["true"])
    dead.wait()
    (run / ".lock").write_text(str(dead.pid))             # a stale lock: taken over
    T.resume(run, updates=3, progress=False, echo=lambda s: None)
    assert run_folder.read_log(run / "log.csv")["update"].tolist() == [2, 3]
    assert not (run / ".lock").exists()


# ---------------------------------------------------------------- issue 25: locks, writes, lines

def test_every_kind_of_lock_file(tmp_path):
    import os
    run = tmp_path / "run"
    run.mkdir()
    for content, message in (("", "does not hold a process id"),
                             ("99999999999999999999", "does not hold a process id"),
                             ("12 34", "does not hold a process id"),
                             (str(os.getpid()), "in use by another process")):
        (run / ".lock").write_text(content)
        with pytest.raises(ValueError, match=message):
            with run_folder.run_lock(run):
                pass
        assert (run / ".lock").read_text() == content          # refused: left as it was
    (run / ".lock").unlink()
    with run_folder.run_lock(run):
        with run_folder.run_lock(run):                               # this process again: nested
            assert (run / ".lock").read_text() == str(os.getpid())
        assert (run / ".lock").exists()
    assert sorted(p.name for p in run.iterdir()) == []          # released, nothing left
    with run_folder.run_lock(tmp_path / "new"):
        pass
    assert not (tmp_path / "new").exists()                      # created here, left empty


def test_experiments_never_clear_a_live_run(tmp_path):
    import os
    run = tmp_path / "run"
    run.mkdir()
    run_folder.mark_run_dir(run)                                     # a folder the project made
    (run / "log.csv").write_text("update\n1\n")
    (run / ".lock").write_text(str(os.getpid()))
    with pytest.raises(ValueError, match="in use by another process"):
        run_folder.clear_run_dir(run)
    assert (run / "log.csv").is_file()
    (run / ".lock").unlink()
    (run / "sub").mkdir()
    run_folder.clear_run_dir(run)
    assert run.is_dir() and [p.name for p in run.iterdir()] == [run_folder.RUN_MARK]


def test_a_folder_the_project_did_not_make_is_never_emptied(tmp_path):
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("years of work")
    with pytest.raises(ValueError, match="not made by this project"):
        run_folder.clear_run_dir(foreign)
    assert (foreign / "thesis.tex").read_text() == "years of work"
    (tmp_path / "link").symlink_to(foreign)
    with pytest.raises(ValueError, match="not a folder"):
        run_folder.clear_run_dir(tmp_path / "link")
    run_folder.clear_run_dir(tmp_path / "new")                       # nothing there: nothing made
    assert not (tmp_path / "new").exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    run_folder.clear_run_dir(empty)                                  # nothing to lose: taken, marked
    assert (empty / run_folder.RUN_MARK).is_file()


def test_runs_without_out_never_share_a_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = T.make_config("smoke")
    folders = {run_folder.new_run_dir(f"{cfg.preset}_x") for _ in range(3)}
    assert len(folders) == 3 and all(f.is_dir() for f in folders)


def test_a_finished_run_is_never_shortened(files, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(files / "run", run)
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    with pytest.raises(ValueError, match="extended, never shortened"):
        T.resume(run, updates=1, progress=False, echo=lambda s: None)
    assert before == {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}


def test_on_off_switches_as_a_person_types_them(monkeypatch):
    from experiments.runner import env_switch
    for text, value in (("1", True), ("true", True), ("YES", True), ("on", True),
                        ("0", False), ("false", False), ("No", False), ("", False)):
        monkeypatch.setenv("CORS_NB_QUICK", text)
        assert env_switch("CORS_NB_QUICK") is value, text
    monkeypatch.setenv("CORS_NB_QUICK", "quick")
    with pytest.raises(ValueError, match="CORS_NB_QUICK='quick'"):
        env_switch("CORS_NB_QUICK")


def test_instance_files_are_written_atomically(tmp_path, monkeypatch):
    maps, starts, goals = E.generate_instances(8, 2, 3, 0.2, seed=0)
    path = tmp_path / "set.npz"
    E.save_instances(path, maps, starts, goals)
    good = path.read_bytes()

    def killed(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(np, "savez_compressed", killed)
    with pytest.raises(KeyboardInterrupt):
        E.save_instances(path, maps, starts, goals)
    assert path.read_bytes() == good and sorted(p.name for p in tmp_path.iterdir()) == ["set.npz"]


def _entry(module: str):
    import importlib
    return importlib.import_module(module).main


OTHERS = [  # (module, argv, message): every entry point's one-line refusal
    ("env", ["testsets", "--out", ""], "--out '': not a folder"),
    ("env", ["testsets", "--out", "README.md"], "--out 'README.md': not a folder"),
    ("env", ["picture", "--out", " "], "not a .png file"),
    ("env", ["picture", "--out", "README.md/x.png"], "not a .png file"),
    ("env", ["picture", "--agents", "4"], "docs/state.png is design.md's picture"),
    ("env", ["movingai", "--out", "README.md"], "not a folder"),
    ("benchmarks.env_speed", ["--episodes", "0"], "--episodes: must be an integer >= 1"),
    ("benchmarks.env_speed", ["--steps", "-3"], "--steps: must be an integer >= 1"),
    ("benchmarks.train_speed", ["--reps", "0"], "--reps: must be an integer >= 1"),
    ("benchmarks.train_speed", ["--threads", "0"], "--threads: must be an integer >= 1"),
    ("benchmarks.eval_threads", ["--limit", "0"], "--limit: must be an integer >= 1"),
    ("experiments.prior_agreement", ["x.pt", "--instances", "0"],
     "--instances: must be an integer >= 1"),
    ("experiments.tune_alpha", ["--init", "x.pt", "--max-move", "nan"],
     "--max-move: must be a finite number >= 0 and <= 1"),
]


@pytest.mark.parametrize("module, argv, message", OTHERS,
                         ids=[f"{m}: {' '.join(a) or repr(a)}" for m, a, _ in OTHERS])
def test_other_entry_points_refuse_with_one_line(module, argv, message, capsys):
    line, out = cli(_entry(module), argv, capsys)
    assert re.search(message, line), line
    assert out == ""


def test_compare_without_results_writes_nothing(tmp_path, monkeypatch):
    from experiments import cors_vs_dhc
    monkeypatch.setattr(cors_vs_dhc, "RESULTS", tmp_path / "none")
    monkeypatch.setattr(cors_vs_dhc, "ROOT", tmp_path)
    with pytest.raises(ValueError, match="no per-seed results"):
        cors_vs_dhc.compare()
    assert not (tmp_path / "results").exists()


def test_closed_stdout_and_ctrl_c_end_with_one_line(files, tmp_path):
    import signal
    import subprocess
    import sys
    from conftest import ROOT, wait_for_state
    reader = subprocess.Popen(f"{sys.executable} evaluate.py --policy greedy --limit 2 | head -1",
                              shell=True, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True)
    out, err = reader.communicate(timeout=120)
    assert len(out.splitlines()) == 1 and "Traceback" not in err and "BrokenPipe" not in err
    # 10^6 smoke updates: no machine finishes them before the signal, so the run is in
    # progress when it comes (checked, not assumed). The second run starts with SIGINT
    # ignored, as `nohup ... &` starts it: train.py takes Ctrl-C's handler back.
    for ignored, run in ((False, tmp_path / "run"), (True, tmp_path / "run_nohup")):
        start = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if ignored else None
        proc = subprocess.Popen([sys.executable, "train.py", "--preset", "smoke", "--updates",
                                 "1000000", "--out", str(run), "--no-progress"], cwd=ROOT,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                preexec_fn=start)
        wait_for_state(lambda: (run / "checkpoint.pt").exists(), proc, "its first checkpoint")
        proc.send_signal(signal.SIGINT)
        err = proc.communicate(timeout=180)[1]
        assert proc.returncode == 1, (ignored, err)
        assert err.strip().splitlines() == [err.strip()]
        assert f"continue with: python train.py --resume {run}" in err
        assert not (run / ".lock").exists()


@pytest.mark.parametrize("how", ["SIGTERM", "SIGKILL"])
def test_a_killed_experiment_stops_its_train_py_and_frees_the_lock(tmp_path, how):
    """issue 41: an experiment's train.py child dies with it (SIGTERM: runner.cli's handler;
    kill -9: the child's death signal), ending as on Ctrl-C: its lock freed, no orphan."""
    import signal
    import subprocess
    import sys
    import time
    from conftest import ROOT, wait_for_state
    out, log = tmp_path / "run", tmp_path / "log.csv"
    code = ("import sys; sys.argv = ['experiment']; from experiments import runner; "
            "runner.cli(lambda argv: runner.train_run(['--preset', 'smoke', '--updates', "
            f"'1000000'], {str(out)!r}, {str(log)!r}))")
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    wait_for_state(lambda: (out / "checkpoint.pt").exists(), proc, "its first checkpoint")
    holder = int((out / ".lock").read_text())          # train.py's pid, not the experiment's
    assert holder != proc.pid
    proc.send_signal(getattr(signal, how))
    proc.wait(timeout=240)
    assert proc.returncode != 0
    deadline = time.monotonic() + 240
    while (out / ".lock").exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not (out / ".lock").exists(), "train.py still holds its lock"
    with pytest.raises(ProcessLookupError):
        for _ in range(1200):                          # gone within a minute of its lock
            os.kill(holder, 0)
            time.sleep(0.05)
    assert not log.exists()                            # an interrupted run's log is not a result


@pytest.mark.parametrize("module, argv, message", [
    ("coop", ["table", "extra"], "takes no argument"),
    ("coop", ["references", "x"], "takes no argument"),
    ("coop", ["bay-table", "none"], "takes no argument"),
    ("coop", ["run", "none", "none", "--seeds", "0"], "named twice"),
    ("coop", ["bay", "max0.5", "none", "max0.5"], "named twice"),
    ("coop", ["run", "near0.5"], "unknown or no arms"),          # a one-map arm, not the mixture's
    ("small_iql", ["table", "x"], "takes no argument"),
    ("small_iql", ["run", "base", "base"], "named twice"),
    ("ablation", ["list", "x"], "takes no argument"),
    ("crowds", ["table", "x"], "takes no argument"),
    ("cors_vs_dhc", ["compare", "x"], "takes no argument"),
    ("coop_maps", ["show", "x"], "takes no argument"),
    ("fig4", ["own", "0.5", "max", "1", "1"], "named twice"),
])
def test_no_silent_fallback_in_the_experiments(module, argv, message):
    """issue 41: a stray argument, a repeated arm or seed, an arm of another study: refused
    with one line before any work, never ignored."""
    import importlib
    main = importlib.import_module(f"experiments.{module}").main
    with pytest.raises(ValueError, match=message):
        main(argv)


@pytest.mark.parametrize("argv, message", [
    (["--train-files", ""], "names no file"),
    (["--val-files", ""], "names no file"),
    (["--init", ""], "names no file"),
    (["--val-files", "testsets/coop/val", "--val-size", "12"], "does not go with --val-size"),
    (["--val-files", "testsets/coop/val", "--val-agents", "1,2"], "does not go with --val-agents"),
])
def test_no_silent_fallback_in_train_flags(argv, message, capsys):
    with pytest.raises(SystemExit):
        T.parse_args(argv)
    assert message in capsys.readouterr().err


def test_resume_is_exact_or_refused(tmp_path):
    """issue 41: config.json edited to fewer updates than made, and --val-files whose
    contents changed, are refused with one line naming the difference."""
    import json
    import shutil
    val = tmp_path / "val"
    val.mkdir()
    shutil.copy("testsets/coop/val/bay.npz", val / "bay.npz")
    cfg = T.make_config("smoke", updates=20, checkpoint_every=10, eval_every=10,
                        val_files=str(val), val_steps=16)
    run = T.train(cfg, out=tmp_path / "run", progress=False, echo=lambda s: None)["out"]
    saved = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**saved, "updates": 10}))
    with pytest.raises(ValueError, match="asks for 10 updates, but its checkpoint has made 20"):
        T.resume(run, progress=False)
    (run / "config.json").write_text(json.dumps(saved))
    maps, starts, goals = E.load_instances(val / "bay.npz")
    E.save_instances(val / "bay.npz", maps[:5], starts[:5], goals[:5])
    with pytest.raises(ValueError, match="--val-files .* differ from those the run was validated"):
        T.resume(run, updates=30, progress=False)


def test_lessons_py_ends_every_failure_with_one_line():
    """issue 41: notebooks/lessons.py, the last entry point without the one-line wrapper."""
    import os
    import subprocess
    import sys
    from conftest import ROOT
    for argv, extra_env, message in [(["bogus"], {}, "choose from loss, results, gif"),
                                     (["loss"], {"MPLBACKEND": "nonexistent"}, "matplotlib")]:
        done = subprocess.run([sys.executable, "notebooks/lessons.py", *argv], cwd=ROOT,
                              capture_output=True, text=True, timeout=120,
                              env={**os.environ, **extra_env})
        assert done.returncode != 0 and "Traceback" not in done.stderr, done.stderr
        assert message in done.stderr.strip().splitlines()[-1]


NUMBERS = ["0", "-1", "999999999999", "1e12", "nan", "inf", "abc"]
"""what the parser walk tries for every numeric flag (issue 41, bounds by one table)"""


def test_every_numeric_train_flag_is_bounded_before_any_work(capsys):
    """Every numeric flag of train.py at 0, -1, huge, nan, inf and a non-number: accepted
    only where Config's rules and model.LIMITS allow it, else refused with one line
    (argparse's or the config's) before anything is built; huge, nan and text never pass."""
    import math
    from model import check_limits
    for f in dataclasses.fields(T.Config):
        if f.type not in (int, float, tuple):
            continue
        flag = "--" + f.name.replace("_", "-")
        for value in NUMBERS:
            try:
                _, overrides = T.parse_args([flag, value])
                cfg = T.make_config("smoke", **overrides)
                check_limits(dataclasses.asdict(cfg))
            except SystemExit:
                err = capsys.readouterr().err.strip().splitlines()
                assert err and "error" in err[-1], (flag, value)
                continue
            except ValueError as err:
                assert "\n" not in str(err), (flag, value)
                continue
            number = float(value) if value not in ("abc",) else math.nan
            bounded = f.name in ("lr", "grad_clip", "epsilon_alpha", "prior_weight",
                                 "prior_crowded_weight", "prior_margin", "seed", "val_seed")
            assert math.isfinite(number) and (abs(number) < 1e9 or bounded), (flag, value)


def _parsers():
    """Every argparse entry point but train.py (walked above through its Config), each
    subcommand's parser on its own: (name, parser)."""
    import argparse
    import importlib
    import sys
    from conftest import ROOT
    sys.path.insert(0, str(ROOT / "notebooks"))
    names = ["evaluate", "env", "benchmarks.env_speed", "benchmarks.eval_threads",
             "benchmarks.train_speed", "experiments.tune_alpha", "experiments.prior_agreement",
             "lessons"]
    for name in names:
        todo = [(name, importlib.import_module(name).build_parser())]
        while todo:
            label, parser = todo.pop()
            yield label, parser
            for action in parser._actions:
                if isinstance(action, argparse._SubParsersAction):
                    todo += [(f"{label} {cmd}", sub) for cmd, sub in action.choices.items()]


def test_every_entry_points_numeric_flags_are_bounded_before_any_work():
    """issue 41, item 3: every numeric flag of every argparse entry point at 0, -1, huge,
    nan, inf and a non-number. Its type (evaluate.at_least / number, bounded by model.LIMITS,
    or a list of choices) either refuses the value with one line, or accepts it within its
    bounds; huge, nan and text never pass, except a seed (2^63 - 1)."""
    import argparse
    import math
    walked = 0
    for label, parser in _parsers():
        for action in parser._actions:
            kind = action.type
            if kind is None or kind is str or action.dest == "help":
                continue
            if kind in (int, float):
                assert action.choices, f"{label} {action.option_strings}: a bare {kind.__name__} " \
                    "without bounds; use evaluate.at_least / number or choices"
            walked += 1
            for value in NUMBERS:
                try:
                    got = kind(value)
                except (argparse.ArgumentTypeError, ValueError, TypeError) as err:
                    assert "\n" not in str(err), (label, action.dest, value)
                    continue
                if action.choices is not None:
                    if got not in action.choices:
                        continue
                    assert got in action.choices
                    continue
                low, high = kind.bounds
                assert math.isfinite(got) and low <= got <= high, (label, action.dest, value)
                assert abs(got) < 1e9 or high == model.LIMITS["seed"], (label, action.dest, value)
    assert walked >= 25


class _Accepted(Exception):
    """raised by a patched command in place of its work: the line was accepted"""


HAND_WRITTEN = [
    ("coop", "fresh", ["fresh", "none", "--seeds", "{}"]),
    ("coop", "run_study", ["bay", "none", "--seeds", "{}"]),
    ("coop", "pilot", ["pilot", "none", "--seeds", "{}"]),
    ("small_iql", "fresh", ["fresh", "base", "--instances", "{}"]),
    ("small_iql", "fresh", ["fresh", "base", "--instance-seed", "{}"], model.LIMITS["seed"]),
    ("small_iql", "run", ["run", "base", "--seeds", "{}"]),
    ("small_iql", "compare", ["compare", "base", "base", "--seeds", "{}"]),
    ("cors_vs_dhc", "run", ["run", "none", "{}"]),
    ("fig4", "twins", ["twins", "{}", "0"]),
    ("fig4", "twins", ["twins", "0.5", "{}"]),
    ("fig4", "own", ["own", "{}", "max", "0"]),
    ("fig4", "own", ["own", "0.5", "max", "{}"]),
]
"""the experiments' hand-written command lines, every numeric argument (the other experiment
commands take names only), with the bound a value must keep (10^6 where not given)"""


@pytest.mark.parametrize("module, work, template, high",
                         [(*case, 10 ** 6)[:4] for case in HAND_WRITTEN])
def test_every_hand_written_numeric_argument_is_bounded(module, work, template, high,
                                                         monkeypatch):
    """The same walk over the experiments' own command lines (runner.seeds_arg, number_arg):
    a value is refused with one line, or reaches the command's work within its bounds."""
    import importlib
    import math
    mod = importlib.import_module(f"experiments.{module}")

    def accepted(*args, **kwargs):
        raise _Accepted(args, kwargs)
    monkeypatch.setattr(mod, work, accepted)
    for value in NUMBERS:
        argv = [a.format(value) for a in template]
        try:
            mod.main(argv)
        except _Accepted as took:
            numbers = [v for v in list(took.args[0]) + list(took.args[1].values())
                       if isinstance(v, (int, float)) and not isinstance(v, bool)]
            assert value in ("0", "-1") or math.isfinite(float(value)) and float(value) <= high, \
                (argv, took.args)
            assert all(math.isfinite(v) and 0 <= v <= high for v in numbers), (argv, numbers)
        except (ValueError, SystemExit) as err:
            assert "\n" not in str(err) or "usage" in str(err).lower() or err.args and \
                str(err.args[0]).startswith(mod.__doc__[:20]), (argv, err)
        else:
            raise AssertionError(f"{argv}: neither refused nor its work reached")


@pytest.mark.parametrize("argv, message", [
    (["coop", "fresh", "none", "--seeds", "0-999999999"], "at most 1000 seeds"),
    (["small_iql", "fresh", "base", "--instances", "100000000"], "must be <= 100000"),
])
def test_experiment_counts_are_bounded_before_any_work(argv, message, capsys):
    import importlib
    main = importlib.import_module(f"experiments.{argv[0]}").main
    with pytest.raises((ValueError, SystemExit)) as caught:
        main(argv[1:])
    assert message in str(caught.value)


def test_a_validation_too_big_for_memory_is_refused_first():
    from model import check_limits
    cfg = T.make_config("smoke", val_instances=10_000, val_size=1024)
    with pytest.raises(ValueError, match="validation would hold"):
        check_limits(dataclasses.asdict(cfg))


def test_a_file_cut_short_or_of_the_wrong_kind_is_named(tmp_path):
    """issue 41: a log CSV or results JSON cut short names its file (one of a study's ~130),
    and a FIFO given as instances is named as what it is."""
    import os
    (tmp_path / "log.csv").write_text("update,loss\n1,0.1\n2")
    with pytest.raises(ValueError, match=r"log.csv: row 3 has fewer fields"):
        run_folder.read_log(tmp_path / "log.csv")
    (tmp_path / "none_s0.json").write_text('{"test": {"bay": [1, 2')
    with pytest.raises(ValueError, match=r"none_s0.json: not valid JSON"):
        run_folder.read_json(tmp_path / "none_s0.json")
    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(ValueError, match="a FIFO"):
        E.instance_files(tmp_path / "fifo")


def test_a_disk_without_room_for_the_checkpoint_is_refused_at_the_start(tmp_path, monkeypatch):
    """issue 41: what a run needs at its end is checked at its start; a full disk is named
    with its path, and nothing is made."""
    import collections
    import shutil as sh
    usage = collections.namedtuple("usage", "total used free")
    monkeypatch.setattr(sh, "disk_usage", lambda path: usage(10 ** 9, 10 ** 9 - 10 ** 6, 10 ** 6))
    with pytest.raises(OSError, match=r"1 MB free on its disk, and a checkpoint of this run"):
        T.train(T.make_config("smoke"), out=tmp_path / "run", progress=False, echo=lambda s: None)
    assert not (tmp_path / "run").exists()


def test_a_policys_declared_network_is_checked_before_any_weight_is_built(tmp_path, monkeypatch):
    """issue 41, item 4: a policy file's declared network against the environment's view,
    this run's network, model.LIMITS and its own weights' shapes, each refusal naming the
    file and the field; a file too big for memory is refused before it is read."""
    net = T.initial_network(T.make_config("smoke"), "cpu")
    cfg = dataclasses.asdict(T.make_config("smoke"))
    state = model.policy_state(net, cfg, {})
    narrow = model.Network(dataclasses.replace(net.config, obs_radius=3))
    cases = {
        "radius.pt": (model.policy_state(narrow, cfg, {}), r"model_config.obs_radius is 3, but "
                      r"the environment's view has 4"),
        "heads.pt": ({**state, "model_config": {**state["model_config"], "heads": 10 ** 6}},
                     r"heads.pt: its model config is refused \(--heads must be <= 64"),
        "zero.pt": ({**state, "model_config": {**state["model_config"], "comm_agents": 0}},
                    r"zero.pt: its model config is refused \(model_config\['comm_agents'\] = 0"),
        "shape.pt": ({**state, "model": {**state["model"],
                                         "advantage.bias": torch.zeros(7)}},
                     r"shape.pt: its weight advantage.bias has shape \(7,\), but its model "
                     r"config .* needs \(5,\)"),
        "int.pt": ({**state, "model": {**state["model"],
                                       "advantage.bias": torch.zeros(5, dtype=torch.int64)}},
                   r"int.pt: its weight advantage.bias is torch.int64, not a float tensor"),
        "nohead.pt": ({**state, "model_config": {k: v for k, v in state["model_config"].items()
                                                 if k != "heads"}},
                      r"nohead.pt: its model config is refused \(model_config lacks heads\)"),
        "missing.pt": ({**state, "model": {k: v for k, v in state["model"].items()
                                           if k != "query.weight"}},
                       r"missing.pt: its weights do not fit its own model config \(missing "
                       r"query.weight\)"),
    }
    built = []
    real = model.Network.__init__
    monkeypatch.setattr(model.Network, "__init__",
                        lambda self, *a, **k: (built.append(torch.get_default_device()),
                                               real(self, *a, **k))[1])
    for name, (content, message) in cases.items():
        torch.save(content, tmp_path / name)
        built.clear()
        with pytest.raises(ValueError, match=message):
            model.load_policy(tmp_path / name)
        assert all(d.type == "meta" for d in built), (name, built)   # no real weights built
    torch.save(state, tmp_path / "good.pt")
    with pytest.raises(ValueError, match=r"good.pt: its network differs from this run's: "
                                         r"model_config.channels 8 \(this run: 64\)"):
        model.load_policy(tmp_path / "good.pt",
                          expect=dataclasses.replace(net.config, channels=64))
    monkeypatch.setattr(model, "_memory_bytes", lambda: 10 ** 5)
    with pytest.raises(ValueError, match=r"good.pt: .* GB, more than half of this machine's"):
        model.load_checkpoint(tmp_path / "good.pt", expect_format=None)


def test_evaluate_json_never_replaces_other_results_unless_told(tmp_path, capsys):
    """issue 41's second sweep: `--json results/greedy_40x40.json --limit 1` replaced the
    stored 200-instance file. Now a file there is replaced only by results that hold all of
    it (a rerun, wall times aside, perhaps with columns added since) or with --overwrite."""
    out = tmp_path / "r.json"
    base = ["--policy", "greedy", "--instances", TEST_SET, "--max-steps", "3", "--json", str(out)]
    evaluate.main([*base, "--limit", "2"])
    first = out.read_text()
    evaluate.main([*base, "--limit", "2"])                   # the same command again: kept
    assert json.loads(out.read_text())["results"][0]["steps"] == \
        json.loads(first)["results"][0]["steps"]
    with pytest.raises(SystemExit, match="already there with other results: nothing written"):
        evaluate.main([*base, "--limit", "1"])
    assert json.loads(out.read_text())["results"][0]["instances"] == 2
    evaluate.main([*base, "--limit", "1", "--overwrite"])
    assert json.loads(out.read_text())["results"][0]["instances"] == 1


@pytest.mark.parametrize("argv, message", [
    (["--sizes", "40", "40"], "--sizes: 40 given twice"),
    (["--instances", TEST_SET, TEST_SET], "given twice; it would be played twice"),
    (["--random", "40", "1", "--random", "40", "1"], r"--random: \(40, 1\) given twice"),
    (["--instances", ""], "--instances: an empty file name"),
    (["--json", ""], "--json needs a file name, got an empty one"),
    (["--gif", "x.gif", "--limit", "1"], "--limit goes with an evaluation, not --gif"),
    (["--limit", "x"], "--limit: must be an integer >= 1"),
])
def test_evaluate_refuses_repeats_empty_names_and_ignored_flags_in_one_line(argv, message):
    import subprocess
    import sys
    from conftest import ROOT
    done = subprocess.run([sys.executable, "evaluate.py", "--policy", "greedy", *argv], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    lines = done.stderr.strip().splitlines()
    assert done.returncode != 0 and len(lines) == 1 and re.search(message, lines[0]), lines


@pytest.mark.parametrize("module, argv", [
    ("experiments.coop", ["bogus"]), ("experiments.small_iql", ["bogus"]),
    ("experiments.fig4", ["twins", "0.5"]), ("experiments.coop_maps", ["x"]),
    ("experiments.movingai", ["x"]), ("experiments.crowds", ["diagnose", ""]),
    ("experiments.small_iql", ["offline", ""]),
    ("experiments.tune_alpha", ["--init", "x.pt", "--out", ""]),
    ("benchmarks.env_speed", ["--steps", "x"]), ("train", ["--updates", "x"]),
    ("env", ["picture", "--size", "3"]), ("env", ["bogus"]), ("evaluate", ["--map", "x.map"]),
])
def test_a_command_line_it_cannot_read_is_one_line_and_its_help_is_asked_for(module, argv):
    import subprocess
    import sys
    from conftest import ROOT
    done = subprocess.run([sys.executable, "-m", module, *argv], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    lines = done.stderr.strip().splitlines()
    assert done.returncode != 0 and len(lines) == 1 and "error" in lines[0], lines
    if module.startswith("experiments.") and argv[0] in ("bogus", "x", "twins"):
        helped = subprocess.run([sys.executable, "-m", module, "--help"], cwd=ROOT,
                                capture_output=True, text=True, timeout=120)
        assert helped.returncode == 0 and helped.stdout.count("python -m") >= 1


def test_tune_alpha_refuses_to_replace_a_stored_table_before_any_work(tmp_path, capsys):
    from experiments import runner, tune_alpha
    (tmp_path / "t.csv").write_text("alpha\n0.1\n")
    with pytest.raises(SystemExit, match="t.csv is already there"):
        tune_alpha.main(["--init", str(evaluate.DEFAULT_CHECKPOINT), "--csv",
                         str(tmp_path / "t.csv"), "--out", str(tmp_path / "runs")])
    assert not (tmp_path / "runs").exists() and not runner.OVERWRITE


def test_a_closed_stdout_after_a_finished_run_ends_quietly(tmp_path, monkeypatch):
    """train.py's closing lines, printed after the run, to a reader that has gone (| head):
    the sweep saw a traceback there. Now run_folder.quiet_broken_pipe ends it (exit 1)."""
    def gone(*args, **kwargs):
        if args and str(args[0]).startswith("done:"):
            raise BrokenPipeError(32, "Broken pipe")
    monkeypatch.setattr(T, "print", gone, raising=False)
    monkeypatch.setattr(T, "quiet_broken_pipe", lambda: (_ for _ in ()).throw(SystemExit(1)))
    with pytest.raises(SystemExit) as ended:
        T.main(["--preset", "smoke", "--updates", "2", "--log-every", "1", "--threads", "1",
                "--no-progress", "--out", str(tmp_path / "run")])
    assert ended.value.code == 1 and (tmp_path / "run" / "policy.pt").is_file()
