"""How often a policy picks the move its expert (PIBT) would, alone and in company.

    python -m experiments.prior_agreement runs/<run>/policy.pt [--agents 4 16] [--instances 30]

Runs the policy greedily on fresh 40x40 instances (seed 4242: neither the
test sets nor the validation set) and, at every step, asks PIBT what it
would do in the same state. Prints, per agent count, the success rate and
the share of agent-steps on which the two agree, split by whether another
agent is in the 9x9 view. PIBT's choice where others are in view depends on
priorities that no local view holds, which bounds what imitation can reach.
"""
import argparse

import numpy as np
import torch

import env
import run_folder
import evaluate
from experiments.runner import cli
import planners
from model import load_policy


@torch.no_grad()
def agreement(net, agents: int, instances: int, seed: int = 4242) -> dict:
    envs = evaluate.make_envs(*env.generate_instances(40, agents, instances, env.TESTSET_DENSITY,
                                                      seed), max_steps=256)
    experts = [planners.PIBT(e) for e in envs]
    K, n = len(envs), agents
    hidden = net.initial_hidden(K * n)
    agree = {True: [], False: []}
    for _ in range(256):
        live = np.repeat([not e.done for e in envs], n)
        if not live.any():
            break
        obs = np.concatenate([e.observe() for e in envs])
        actions, hidden = evaluate.network_step(net, np.stack([e.positions for e in envs]), obs,
                                                hidden)
        expert = np.concatenate([p() for p in experts])
        crowded = obs[:, 0].any((1, 2))
        for c in (True, False):
            agree[c] += list((actions == expert)[live & (crowded == c)])
        for k, e in enumerate(envs):
            if not e.done:
                e.step(actions[k * n:(k + 1) * n])
    solved = np.mean([(e.positions == e.goals).all() for e in envs])
    return dict(solved=solved, crowded=np.mean(agree[True]), alone=np.mean(agree[False]),
                crowded_steps=len(agree[True]), alone_steps=len(agree[False]))


def build_parser() -> argparse.ArgumentParser:
    """prior_agreement.py's command line (the parser walk of tests/test_bad_inputs.py reads it)."""
    p = run_folder.OneLineParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("policy")
    p.add_argument("--agents", nargs="+", type=evaluate.at_least(1, "max_agents"), default=[4, 16])
    p.add_argument("--instances", type=evaluate.at_least(1, "instances"), default=30)
    p.add_argument("--threads", type=evaluate.threads, default=1)
    return p


def main(argv=None):
    p = build_parser()
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    for n in args.agents:
        if 2 * n > 40 * 40:
            p.error(f"--agents {n}: a 40x40 map holds at most {40 * 40 // 2} agents")
    net, _ = load_policy(args.policy)
    print(f"{'agents':>6} {'success':>8} {'agree, others in view':>22} {'agree, alone':>13}")
    for n in args.agents:
        r = agreement(net, n, args.instances)
        print(f"{n:>6} {r['solved']:>8.2f} {r['crowded']:>13.3f} ({r['crowded_steps']:>6})"
              f" {r['alone']:>6.3f} ({r['alone_steps']:>6})")


if __name__ == "__main__":
    cli(main)
