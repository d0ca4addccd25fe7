"""Network and learner speed on this machine: prints a table.

    python -m benchmarks.train_speed [--sizes cpu paper] [--precisions auto float32 bf16]
                                     [--reps 3] [--threads 1] [--no-dhc]

encoder  : `Network.encode` on 1280 observations (no gradient), ms: where bf16
           is emulated (no AVX512-BF16 / AMX) it is ~10x float32's
acting   : one batched forward (`Network.step`) for 64 agents, agent-steps/s
learner  : one `train.Learner.update` at the preset's batch (agent-sequences of
           burn-in 8 + 20 trained steps + 2, 10 agents per chunk), counting
           every TD target it trains on
DHC-style: the update DHC's learner makes: batch 192 sequences of 16 + 2
           steps with 10 agents each, the loss on agent 0's last step only,
           i.e. 192 TD targets per update, on the same network
"""
import argparse
import time

import numpy as np
import torch
from torch.nn import functional as F

import train
from benchmarks import count, machine_line, threads
from experiments.runner import cli
import run_folder
from model import PRECISIONS, Network, comm_neighbours, count_parameters

SIZES = tuple(name for name in train.PRESETS if name != "smoke")  # their networks and batches


def fake_replay(cfg, agents=10, episodes=40, length=60, seed=0):
    rng = np.random.default_rng(seed)
    replay = train.Replay(cfg)
    for _ in range(episodes):
        obs = rng.random((length + 1, agents, 6, 9, 9)) < 0.3
        rewards = np.full((length, agents), -0.075, np.float32)
        ret, boot, hor = train.n_step_targets(rewards, False, cfg.n_step, cfg.gamma)
        comm = np.stack([comm_neighbours(rng.integers(0, 8, (agents, 2)))
                         for _ in range(length + 1)])
        replay.add(train.Episode(obs=np.packbits(obs.reshape(length + 1, agents, -1), axis=-1),
                             hidden=np.zeros((length + 1, agents, cfg.hidden), np.float16),
                             comm=comm.astype(np.int8),
                             actions=rng.integers(0, 5, (length, agents)).astype(np.int8),
                             returns=ret, bootstrap=boot, horizon=hor, view_shape=(6, 9, 9)))
    return replay


def timed(fn, reps, warm_up=True):
    if warm_up:
        fn()
    t0 = time.perf_counter()
    for _ in range(reps):
        out = fn()
    return (time.perf_counter() - t0) / reps, out


def dhc_style_update(net, target, opt, batch=192, agents=10, steps=16, forward=2):
    S, N = steps + forward, batch * agents
    obs = (torch.rand(S, N, 6, 9, 9) < 0.3).float()
    comm = torch.randint(-1, N, (S, N, 2))
    h0 = net.initial_hidden(N)
    with torch.no_grad():
        q_next, _ = target.sequence(obs, h0, comm)
    q, _ = net.sequence(obs[:steps], h0, comm[:steps])
    agent0 = torch.arange(batch) * agents
    y = -0.075 + 0.99 ** forward * q_next[-1, agent0].max(-1).values
    loss = F.huber_loss(q[-1, agent0, 0], y)
    opt.zero_grad()
    loss.backward()
    opt.step()
    return batch


def build_parser() -> argparse.ArgumentParser:
    """train_speed.py's command line (the parser walk of tests/test_bad_inputs.py reads it)."""
    p = run_folder.OneLineParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", nargs="+", default=["cpu", "paper"], choices=list(SIZES))
    p.add_argument("--precisions", nargs="+", default=["auto"], choices=PRECISIONS,
                   help="encoder precisions to time; auto: bf16 only where native [auto]")
    p.add_argument("--reps", type=count("reps"), default=3)
    p.add_argument("--threads", type=threads, default=1)
    p.add_argument("--no-dhc", action="store_true", help="skip the DHC-style column (slow)")
    return p


def main(argv=None):
    p = build_parser()
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    print(machine_line() + f"; {args.threads} torch thread(s)")
    print(f"{'network':>8} {'precision':>9} {'params':>9} {'enc ms':>7} {'act ms/64':>9} "
          f"{'act ag-st/s':>11} "
          f"{'upd s':>7} {'TD/s':>8} {'DHC upd s':>9} {'DHC TD/s':>8} {'ratio':>6}")
    for name in args.sizes:
        cfg = train.make_config(name, device="cpu")
        for precision in args.precisions:
            torch.manual_seed(0)
            net = Network(cfg.model_config()).set_precision(precision)
            with torch.no_grad():
                obs = (torch.rand(64, 6, 9, 9) < 0.3).float()
                comm = torch.from_numpy(comm_neighbours(
                    np.random.default_rng(0).integers(0, 12, (64, 2))))
                act, _ = timed(lambda: net.step(obs, net.initial_hidden(64), comm), 20)
                many = (torch.rand(1280, 6, 9, 9) < 0.3).float()
                enc, _ = timed(lambda: net.encode(many), args.reps)
            learner = train.Learner(cfg, net, torch.device("cpu"))
            replay, rng = fake_replay(cfg), np.random.default_rng(0)
            upd, metrics = timed(lambda: learner.update(replay, rng), args.reps)
            ours = metrics["targets"] / upd
            dhc_text = f"{'-':>9} {'-':>8} {'-':>6}"
            if not args.no_dhc:
                opt = torch.optim.Adam(net.parameters(), lr=1e-4)
                slow = name == "paper"  # about a minute per DHC-style update at the paper size
                dhc, targets = timed(lambda: dhc_style_update(net, learner.target, opt),
                                     1 if slow else args.reps, warm_up=not slow)
                dhc_text = f"{dhc:>9.1f} {targets / dhc:>8.1f} {ours / (targets / dhc):>6.0f}"
            print(f"{name:>8} {net.precision:>9} {count_parameters(net):>9} {enc * 1e3:>7.0f} "
                  f"{act * 1e3:>9.1f} "
                  f"{64 / act:>11.0f} {upd:>7.2f} {ours:>8.0f} {dhc_text}", flush=True)


if __name__ == "__main__":
    cli(main)
