"""Train CoRS-DHC in one process: IQL over a shared DHC network, CoRS rewards.

    python train.py                          # the CPU preset (about an hour on 2 cores)
    python train.py --preset smoke           # about 15 s, to see every piece run
    python train.py --term none              # plain DHC rewards
    python train.py --resume runs/NAME       # continue a killed run

Top to bottom in the order of the algorithm (docs/design.md §4): curriculum ->
replay (prioritized episode chunks) -> actors (lock-stepped environments, per-actor
epsilon) -> learner (2-step DQN on sequences, target network) -> the demonstration
prior (not in the paper) -> checkpoints -> the loop -> the command line. The settings
and their flags live in config.py, validation in evaluate.py, the run folder and its
log in run_folder.py.

Shape letters (docs/design.md §0, one meaning in every file): T steps, N agents
(flat over a batch), D hidden, n agents of one episode, L its length, S = burn-in + T + n-step.
"""
import collections
import importlib
import dataclasses
import json
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F
from tqdm import tqdm

import cors
import evaluate
import planners
import run_folder
from env import GridEnv, Rewards, instance_files, random_instance
from config import PRESETS, Config, make_config, parse_args  # noqa: F401 -- train.Config etc.
from model import (CHECKPOINT_FORMAT, Network, check_limits, comm_neighbours, load_checkpoint,
                   load_policy, policy_state, resolve_device)
from run_folder import (check_new_run_dir, mark_run_dir, one_line, quiet_broken_pipe,
                        remove_stale_temporaries, run_lock, save_atomic, write_text_atomic)


# ============================================================== curriculum

class Curriculum:
    """DHC's curriculum (paper §V): settings (agents, size), each episode on a
    uniformly drawn unlocked one; a setting at >= unlock_success over its last
    unlock_window episodes unlocks (agents + 1, size) and (agents, size + 5)."""

    def __init__(self, cfg: Config, pool: list | None = None):
        """`pool`: the --train-files instances; their (agents, file name) are the settings."""
        self.cfg = cfg
        self.unlocked = [(cfg.start_agents, cfg.start_size)]
        if pool:
            self.unlocked = [(s.shape[1], name) for name, _, s, _ in pool]
        elif not cfg.curriculum:
            self.unlocked = [(n, size) for n in range(cfg.start_agents, cfg.max_agents + 1)
                             for size in range(cfg.start_size, cfg.max_size + 1, cfg.size_step)]
            self.unlocked += [(int(n), cfg.max_size) for n in cfg.crowd_agents]
        self.history = {s: collections.deque(maxlen=cfg.unlock_window) for s in self.unlocked}

    def sample(self, rng: np.random.Generator) -> tuple:
        return self.unlocked[rng.integers(len(self.unlocked))]

    def record(self, setting: tuple, success: bool) -> list:
        """Returns the settings this episode unlocked."""
        past = self.history[setting]
        past.append(success)
        if not self.cfg.curriculum:       # a fixed mixture (random maps or --train-files)
            return []
        new = []
        if len(past) == past.maxlen and np.mean(past) >= self.cfg.unlock_success:
            n, size = setting
            for cand in ((n + 1, size), (n, size + self.cfg.size_step)):
                if (cand[0] <= self.cfg.max_agents and cand[1] <= self.cfg.max_size
                        and cand not in self.history):
                    self.unlocked.append(cand)
                    self.history[cand] = collections.deque(maxlen=self.cfg.unlock_window)
                    new.append(cand)
        return new

    def success(self) -> dict:
        return {s: float(np.mean(h)) if h else float("nan") for s, h in self.history.items()}

    def state_dict(self) -> dict:
        return {"unlocked": self.unlocked, "history": {s: list(h) for s, h in self.history.items()}}

    def load_state_dict(self, state: dict):
        self.unlocked = [tuple(s) for s in state["unlocked"]]
        self.history = {tuple(s): collections.deque(h, maxlen=self.cfg.unlock_window)
                        for s, h in state["history"].items()}


# ============================================================== replay

@dataclasses.dataclass
class Episode:
    """One finished episode of L steps, all its agents (n)."""

    obs: np.ndarray         # (L+1, n, 61) uint8: bit-packed 6x9x9 views, o_0 .. o_L
    hidden: np.ndarray      # (L+1, n, D) float16: GRU state fed into step t
    comm: np.ndarray        # (L+1, n, k) int8: comm_neighbours, -1 none
    actions: np.ndarray     # (L, n) int8
    returns: np.ndarray     # (L, n) float32: n-step shaped return from step t
    bootstrap: np.ndarray   # (L,) float32: gamma^m, 0 where the episode terminated within m
    horizon: np.ndarray     # (L,) int: m = min(n_step, L - t), where the bootstrap obs is
    view_shape: tuple
    expert: np.ndarray = None   # (L, n) uint8: bit a set where the prior's expert approves action a
    floor: np.ndarray = None    # (L, n) float32: return-to-go of a terminated episode (--mc-bound)

    @property
    def steps(self):
        return len(self.actions)


def return_to_go(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """(L, n) G_t = sum_{l >= 0} gamma^l r_{t+l} of an episode that terminated at L: the return
    its actions went on to get, so Q*(o_t, a_t) >= G_t where the world is deterministic."""
    out = np.zeros_like(rewards, dtype=np.float32)
    g = np.zeros(rewards.shape[1:], np.float64)
    for t in range(len(rewards) - 1, -1, -1):
        g = rewards[t] + gamma * g
        out[t] = g
    return out


def n_step_targets(rewards: np.ndarray, terminated: bool, n_step: int, gamma: float):
    """(returns (L, n), bootstrap (L,), horizon (L,)) of the n-step target
    y_t = sum_{l<m} gamma^l r_{t+l} + bootstrap_t * max_a Q'(o_{t+m}, a).
    Easy to overlook: a truncated episode still bootstraps from its last obs."""
    L = len(rewards)
    t = np.arange(L)
    horizon = np.minimum(n_step, L - t)
    returns = np.zeros_like(rewards, dtype=np.float32)
    for l in range(n_step):
        live = l < horizon
        returns[live] += gamma ** l * rewards[t[live] + l]
    bootstrap = gamma ** horizon
    if terminated:
        bootstrap = np.where(t + horizon == L, 0.0, bootstrap)
    return returns, bootstrap.astype(np.float32), horizon


class Replay:
    """Episodes cut into chunks of seq_len steps (R2D2); chunks are sampled in
    proportion to priority^alpha and weighted by importance (DHC's alpha, beta)."""

    def __init__(self, cfg: Config):
        self.cfg = cfg
        self.episodes: collections.deque = collections.deque()
        self.chunks: list = []                 # (episode, first step)
        self.priority = np.zeros(0)
        self.width = np.zeros(0, dtype=int)    # agents per chunk
        self.agent_steps = 0

    def add(self, episode: Episode):
        starts = range(0, episode.steps, self.cfg.seq_len)
        top = self.priority.max() if len(self.priority) else 1.0
        self.episodes.append(episode)
        self.chunks += [(episode, s) for s in starts]
        self.priority = np.append(self.priority, np.full(len(starts), top))
        self.width = np.append(self.width, np.full(len(starts), episode.actions.shape[1]))
        self.agent_steps += episode.steps * episode.actions.shape[1]
        while self.agent_steps > self.cfg.buffer_agent_steps and len(self.episodes) > 1:
            old = self.episodes.popleft()
            k = math.ceil(old.steps / self.cfg.seq_len)
            self.chunks, self.priority, self.width = (self.chunks[k:], self.priority[k:],
                                                      self.width[k:])
            self.agent_steps -= old.steps * old.actions.shape[1]

    def sample(self, rng: np.random.Generator, agents: int):
        """Chunks, drawn by priority, until their agents add up to `agents`."""
        p = self.priority ** self.cfg.prio_alpha
        p /= p.sum()
        idx = rng.choice(len(p), agents, p=p)      # enough draws: every chunk has >= 1 agent
        before = np.cumsum(self.width[idx]) - self.width[idx]
        idx = idx[before < agents]
        weight = (len(p) * p[idx]) ** -self.cfg.prio_beta
        weight /= (len(p) * p.min()) ** -self.cfg.prio_beta     # the largest possible weight
        return idx, weight, self._collate([self.chunks[i] for i in idx])

    def update(self, idx, td_max, td_mean):
        eta = self.cfg.prio_eta
        self.priority[idx] = eta * td_max + (1 - eta) * td_mean + 1e-6

    def window(self, chunks):
        """Where each chunk goes in a batch window of S steps (index 0: `burn_in` steps before
        its first), agents side by side. Yields (episode, (lo, hi, window indices of its obs
        lo..hi-1), agent columns, (steps t with a TD target, their window indices))."""
        col = 0
        for ep, start in chunks:
            a = start - self.cfg.burn_in             # episode step at window index 0
            lo = max(a, 0)
            hi = min(a + self.cfg.burn_in + self.cfg.seq_len + self.cfg.n_step, ep.steps + 1)
            t = np.arange(start, min(start + self.cfg.seq_len, ep.steps))
            n = ep.actions.shape[1]
            yield ep, (lo, hi, np.arange(lo, hi) - a), slice(col, col + n), (t, t - a)
            col += n

    def _collate(self, chunks) -> dict:
        cfg = self.cfg
        S = cfg.burn_in + cfg.seq_len + cfg.n_step
        N = sum(ep.actions.shape[1] for ep, _ in chunks)
        first = chunks[0][0]
        obs = np.zeros((S, N, first.obs.shape[2]), np.uint8)
        comm = np.full((S, N, first.comm.shape[2]), -1, np.int64)
        valid = np.zeros((S, N), bool)             # a real step (hidden state advances)
        trained = np.zeros((S, N), bool)           # ... that gets a TD target
        actions = np.zeros((S, N), np.int64)
        returns = np.zeros((S, N), np.float32)
        bootstrap = np.zeros((S, N), np.float32)
        boot_at = np.zeros((S, N), np.int64)
        expert = np.zeros((S, N), np.uint8)        # 0: no label
        floor = np.full((S, N), -np.inf, np.float32)   # no bound
        hidden = np.zeros((N, first.hidden.shape[2]), np.float32)
        for ep, (lo, hi, k), cols, (t, kt) in self.window(chunks):
            obs[k, cols] = ep.obs[lo:hi]
            local = ep.comm[lo:hi].astype(np.int64)      # int8 on disk: widen before offsetting
            comm[k, cols] = np.where(local >= 0, local + cols.start, -1)
            valid[k, cols] = True
            hidden[cols] = ep.hidden[lo]
            trained[kt, cols] = True
            actions[kt, cols] = ep.actions[t]
            returns[kt, cols] = ep.returns[t]
            bootstrap[kt, cols] = ep.bootstrap[t, None]
            boot_at[kt, cols] = (kt + ep.horizon[t])[:, None]
            if ep.expert is not None:
                expert[kt, cols] = ep.expert[t]
            if ep.floor is not None:
                floor[kt, cols] = ep.floor[t]
        view = first.view_shape
        obs = np.unpackbits(obs, axis=-1, count=int(np.prod(view))).reshape(S, N, *view)
        return dict(obs=obs, comm=comm, valid=valid, trained=trained, actions=actions,
                    returns=returns, bootstrap=bootstrap, boot_at=boot_at, hidden=hidden,
                    expert=expert, floor=floor,
                    agents=np.array([ep.actions.shape[1] for ep, _ in chunks]))

    def state_dict(self):
        return {"episodes": [dataclasses.asdict(e) for e in self.episodes],
                "priority": self.priority}

    def load_state_dict(self, state):
        self.episodes, self.chunks, self.agent_steps = collections.deque(), [], 0
        self.priority, self.width = np.zeros(0), np.zeros(0, dtype=int)
        for e in state["episodes"]:
            self.add(Episode(**e))
        self.priority = np.array(state["priority"], dtype=float)   # a copy: updates write into it


# ============================================================== actors

def epsilons(num_envs: int, base: float = 0.4, alpha: float = 7.0) -> np.ndarray:
    """DHC/Ape-X per-actor exploration: eps_k = base^(1 + alpha k/(K-1)), base 0.4, alpha 7."""
    return base ** (1 + alpha * np.arange(num_envs) / max(num_envs - 1, 1))


class Actors:
    """`num_envs` environments stepped together, one batched forward for all
    their agents; finished episodes go to the replay."""

    def __init__(self, cfg: Config, net: Network, curriculum: Curriculum, rng: np.random.Generator,
                 pool: list | None = None):
        self.cfg, self.net, self.curriculum, self.rng = cfg, net, curriculum, rng
        self.eps = epsilons(cfg.num_envs, cfg.epsilon_base, cfg.epsilon_alpha)
        self.rewards = Rewards()
        self.expert_rng = np.random.default_rng([cfg.seed, 7])    # PIBT's ties, if random
        self.pool = pool                  # --train-files: (name, maps, starts, goals) each
        self.instance_rng = np.random.default_rng([cfg.seed, 2])  # draws from the pool only
        self.slots = [self._new_episode() for _ in range(cfg.num_envs)]

    def planner(self, grid_env: GridEnv):
        ties = self.expert_rng if self.cfg.expert_ties == "random" else None
        return planners.PIBT(grid_env, ties) if self.cfg.prior == "pibt" else None

    def _new_episode(self) -> dict:
        if self.pool:                     # a file, then one of its instances: maps weigh alike
            name, maps, starts, goals = self.pool[self.instance_rng.integers(len(self.pool))]
            k = self.instance_rng.integers(len(maps))
            setting = n, _ = (starts.shape[1], name)
            env = self.make_env(maps[k], starts[k], goals[k])
        else:
            setting = self.curriculum.sample(self.rng)
            n, size = setting
            density = None if self.cfg.density < 0 else self.cfg.density
            env = self.make_env(*random_instance(self.rng, size, n, density))
        obs, _ = env.reset()
        return dict(env=env, setting=setting, obs=obs, hidden=self.net.initial_hidden(n),
                    planner=self.planner(env.env), record=collections.defaultdict(list),
                    still=np.zeros(n, int))

    def make_env(self, grid, starts, goals) -> cors.ShapedEnv:
        return cors.ShapedEnv(GridEnv(grid, starts, goals, rewards=self.rewards,
                                      max_steps=self.cfg.episode_steps, conflict=self.cfg.conflict),
                              term=self.cfg.term, alpha=self.cfg.alpha)

    @torch.no_grad()
    def step(self, replay: Replay, warm_up: bool = False) -> tuple:
        """One step of every environment; returns (agent-steps, finished
        episodes). `warm_up`: uniformly random actions (every env's eps = 1)."""
        device = self.net.advantage.weight.device
        comm, offset = [], 0
        for s in self.slots:
            near = comm_neighbours(s["env"].positions, self.net.config.comm_agents,
                                   self.net.config.obs_radius)
            s["comm"] = near
            comm.append(np.where(near >= 0, near + offset, -1))
            offset += len(near)
        obs = torch.from_numpy(np.concatenate([s["obs"] for s in self.slots])).to(device)
        hidden = torch.cat([s["hidden"] for s in self.slots])
        q, new_hidden = self.net.step(obs.float(), hidden,
                                      torch.from_numpy(np.concatenate(comm)).to(device))
        greedy = q.argmax(1).cpu().numpy()
        finished, col = [], 0
        for k, s in enumerate(self.slots):
            env, n = s["env"], len(s["obs"])
            rec = s["record"]
            if self.cfg.prior == "greedy":        # labels: bit sets of approved moves
                rec["expert"].append(planners.greedy_mask(s["obs"]))
                move = planners.first_bit(rec["expert"][-1])
            elif self.cfg.prior == "pibt":
                move, approve = s["planner"](), self.cfg.expert_ties == "approve"
                rec["expert"].append(s["planner"].equals(move) if approve else
                                     np.left_shift(1, move).astype(np.uint8))
            explore = self.rng.random(n) < (1.0 if warm_up else self.eps[k])
            actions = np.where(explore, self.rng.integers(0, 5, n), greedy[col:col + n])
            if k < self.cfg.demo_envs:        # a demonstration: the expert's own move
                actions = move
            elif self.cfg.actor_escape:       # the stall escape: its own history only
                stalled = s["still"] >= self.cfg.actor_escape
                actions = np.where(stalled, self.rng.integers(0, 5, n), actions)
            rec["obs"].append(s["obs"])
            rec["hidden"].append(s["hidden"])
            rec["comm"].append(s["comm"])
            rec["actions"].append(actions)
            before = env.positions
            obs, shaped, terminated, truncated, info = env.step(actions)
            stays = (env.positions == before).all(1) & (env.positions != env.goals).any(1)
            s["still"] = np.where(stays, s["still"] + 1, 0)
            rec["rewards"].append(shaped)
            rec["raw"].append(info["raw_rewards"])
            s["obs"], s["hidden"] = obs, new_hidden[col:col + n]
            col += n
            if terminated or truncated:
                finished.append(self._finish(s, terminated, replay, demo=k < self.cfg.demo_envs))
                self.slots[k] = self._new_episode()
        return len(greedy), finished

    def state_dict(self) -> dict:
        """The episodes in flight, as arrays: a resumed run goes on with them."""
        slots = []
        for s in self.slots:
            env, planner = s["env"].env, s["planner"]
            record = {k: torch.stack(v) if k == "hidden" else np.stack(v)
                      for k, v in s["record"].items() if v}
            slots.append(dict(setting=list(s["setting"]), obstacles=env.obstacles,
                              starts=env.starts, goals=env.goals, positions=env.positions,
                              t=env.t, obs=s["obs"], hidden=s["hidden"], record=record,
                              still=s["still"],
                              planner=None if planner is None else (planner.priority, planner.t)))
        return {"slots": slots, "expert_rng": self.expert_rng.bit_generator.state,
                "rng": self.rng.bit_generator.state,
                "instance_rng": self.instance_rng.bit_generator.state}

    def load_state_dict(self, state: dict):
        self.slots = []
        self.expert_rng.bit_generator.state = state["expert_rng"]
        if "rng" in state:                  # checkpoints before the actors had their own
            self.rng.bit_generator.state = state["rng"]
        if "instance_rng" in state:         # ... and before --train-files
            self.instance_rng.bit_generator.state = state["instance_rng"]
        for s in state["slots"]:
            env = self.make_env(s["obstacles"], s["starts"], s["goals"])
            env.env.positions, env.env.t = np.array(s["positions"]), s["t"]
            planner = self.planner(env.env)
            if s["planner"] is not None:
                planner.priority, planner.t = s["planner"]
            record = collections.defaultdict(list, {k: list(v) for k, v in s["record"].items()})
            self.slots.append(dict(env=env, setting=tuple(s["setting"]), obs=s["obs"],
                                   hidden=s["hidden"], planner=planner, record=record,
                                   still=np.array(s["still"])))

    def episode(self, s: dict, terminated: bool) -> Episode:
        """The finished episode of slot `s`, as the replay stores it."""
        cfg, rec = self.cfg, s["record"]
        near = comm_neighbours(s["env"].positions, self.net.config.comm_agents,
                               self.net.config.obs_radius)
        obs = np.stack(rec["obs"] + [s["obs"]])                            # (L+1, n, 6, 9, 9)
        hidden = torch.stack(rec["hidden"] + [s["hidden"]]).cpu().numpy()
        rewards = np.stack(rec["rewards"]).astype(np.float32)
        returns, bootstrap, horizon = n_step_targets(rewards, terminated, cfg.n_step, cfg.gamma)
        return Episode(
            obs=np.packbits(obs.reshape(*obs.shape[:2], -1), axis=-1),
            hidden=hidden.astype(np.float16), comm=np.stack(rec["comm"] + [near]).astype(np.int8),
            actions=np.stack(rec["actions"]).astype(np.int8), returns=returns,
            bootstrap=bootstrap, horizon=horizon, view_shape=obs.shape[2:],
            expert=np.stack(rec["expert"]) if rec["expert"] else None,
            floor=return_to_go(rewards, cfg.gamma) if cfg.mc_bound and terminated else None)

    def _finish(self, s: dict, terminated: bool, replay: Replay, demo: bool) -> dict:
        replay.add(self.episode(s, terminated))
        rewards = np.stack(s["record"]["rewards"]).astype(np.float32)
        raw = np.stack(s["record"]["raw"])
        unlocked = [] if demo else self.curriculum.record(s["setting"], terminated)
        return dict(setting=s["setting"], success=terminated, demo=demo, steps=len(rewards),
                    raw_return=float(raw.sum(0).mean()),
                    shaped_return=float(rewards.sum(0).mean()), unlocked=unlocked)


class Pending(list):
    """Finished episodes held back from the replay until the update that ran
    beside their collection is done (Actors.step adds to anything with .add)."""

    add = list.append


class Worker(threading.Thread):
    """fn(*args) in a second thread; join() re-raises what it raised. Acting
    is numpy and a small forward, learning is torch kernels that release the
    GIL: on two cores the two overlap (docs/experiments/speed.md)."""

    def __init__(self, fn, *args):
        super().__init__(daemon=True)
        self.fn, self.args, self.error = fn, args, None
        self.start()

    def run(self):
        try:
            self.fn(*self.args)
        except BaseException as err:      # noqa: BLE001 -- handed to the caller in join()
            self.error = err

    def join(self, timeout=None):
        super().join(timeout)
        if self.error is not None:
            raise self.error


# ============================================================== learner

def reschedule(sched, lr: float, milestones: list):
    """A resumed MultiStepLR with other milestones (a run extended by
    --updates): the new ones, and the learning rate they give at its step."""
    if sorted(sched.milestones.elements()) == sorted(milestones):
        return                                           # an exact resume: untouched
    sched.milestones = collections.Counter(milestones)
    passed = sum(m <= sched.last_epoch for m in milestones)
    for group in sched.optimizer.param_groups:
        group["lr"] = lr * sched.gamma ** passed
    sched._last_lr = [group["lr"] for group in sched.optimizer.param_groups]


class Learner:
    """DQN on sequences (DHC): Huber loss on n-step targets from a target network,
    Adam with a step schedule, gradient-norm clip; with `--prior`, plus the margin
    loss. Unlike DHC (agent 0 and the last step of each sequence only), every agent
    and step of a chunk gets a TD target: n x T targets from one forward pass."""

    def __init__(self, cfg: Config, net: Network, device):
        self.cfg, self.net, self.device = cfg, net, device
        self.target = Network(net.config).to(device).set_precision(net.precision)
        self.target.load_state_dict(net.state_dict())
        self.target.requires_grad_(False)
        self.opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
        milestones = [int(f * cfg.updates) for f in cfg.lr_milestones]
        self.sched = torch.optim.lr_scheduler.MultiStepLR(self.opt, milestones, gamma=0.5)
        self.updates = 0
        self.average = None
        if cfg.ema > 0:
            self.average = Network(net.config).to(device).set_precision(net.precision)
            self.average.load_state_dict(net.state_dict())
            self.average.requires_grad_(False)

    @property
    def policy(self) -> Network:
        """The weights validation plays and policy.pt holds: the average with --ema."""
        return self.net if self.average is None else self.average

    def update(self, replay: Replay, rng: np.random.Generator) -> dict:
        """One step on a batch drawn from `replay` by priority; its chunks'
        priorities then follow their new |td|."""
        idx, weight, batch = replay.sample(rng, self.cfg.batch_size)
        stats, td_max, td_mean = self.learn(weight, batch)
        replay.update(idx, td_max, td_mean)
        return stats

    def learn(self, weight: np.ndarray, b: dict) -> tuple:
        """One gradient step on collated batch `b` with importance weights
        per chunk; returns (stats, max |td| per chunk, mean |td| per chunk)."""
        cfg = self.cfg
        agents = b["agents"]
        q, q_taken, y, mask, obs, expert = self.td(b)
        w = torch.from_numpy(np.repeat(weight, agents)).float().to(self.device)    # (N,)
        loss = (F.huber_loss(q_taken, y, reduction="none") * mask * w).sum() / mask.sum()
        prior = torch.zeros(())
        if cfg.prior != "none":
            prior = prior_loss(cfg, q, obs, expert, mask)
            loss = loss + prior
        if not math.isfinite(value := loss.item()):
            raise ValueError(f"update {self.updates + 1}: the loss is {value} (try a smaller --lr)")
        self.opt.zero_grad()
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.net.parameters(), cfg.grad_clip)
        self.opt.step()
        self.sched.step()
        self.updates += 1
        if self.average is not None:                        # Polyak averaging of the weights
            online = self.net.state_dict()
            with torch.no_grad():
                for key, a in self.average.state_dict().items():
                    if a.is_floating_point():
                        a.lerp_(online[key], 1 - cfg.ema)
                    else:
                        a.copy_(online[key])
        if self.updates % cfg.target_every == 0:
            self.target.load_state_dict(self.net.state_dict())
        # chunk priorities from |td| over each chunk's agents and steps
        err = ((y - q_taken).detach().abs() * mask).cpu().numpy()
        cols = np.cumsum(np.r_[0, agents])
        td_max = np.maximum.reduceat(err.max(0), cols[:-1])
        td_mean = np.add.reduceat(err.sum(0), cols[:-1]) / np.maximum(
            np.add.reduceat(mask.sum(0).cpu().numpy(), cols[:-1]), 1)
        stats = dict(loss=loss.item(), prior=prior.item(), td_loss=loss.item() - prior.item(),
                     q=q_taken.detach().mean().item(),
                     grad_norm=float(grad_norm), targets=int(mask.sum().item()))
        return stats, td_max, td_mean

    def td(self, b: dict) -> tuple:
        """Q (T, N, 5), Q of the taken actions (T, N), their targets y (T, N),
        the mask of steps with a target, the observations and expert labels
        of those T steps, for one collated batch `b`."""
        cfg = self.cfg
        t = {k: torch.from_numpy(v).to(self.device) for k, v in b.items() if k != "agents"}
        obs, comm, valid = t["obs"].float(), t["comm"], t["valid"]
        B, T = cfg.burn_in, cfg.seq_len
        with torch.no_grad():
            _, h = self.net.sequence(obs[:B], t["hidden"], comm[:B], valid[:B])   # burn-in
            q_next, _ = self.target.sequence(obs, t["hidden"], comm, valid)        # (S, N, 5)
            if cfg.double_q:                    # van Hasselt et al. 2016, Eq. 4
                pick = self.net.sequence(obs, t["hidden"], comm, valid)[0].argmax(-1, keepdim=True)
                best_next = q_next.gather(-1, pick)[..., 0].gather(0, t["boot_at"])
            else:
                best_next = q_next.max(-1).values.gather(0, t["boot_at"])          # (S, N)
            y = (t["returns"] + t["bootstrap"] * best_next)[B:B + T]               # (T, N)
            if cfg.mc_bound:
                y = torch.maximum(y, t["floor"][B:B + T])
        q, _ = self.net.sequence(obs[B:B + T], h, comm[B:B + T], valid[B:B + T])  # (T, N, 5)
        q_taken = q.gather(-1, t["actions"][B:B + T, :, None])[..., 0]            # (T, N)
        return (q, q_taken, y, t["trained"][B:B + T].float(), obs[B:B + T], t["expert"][B:B + T])

    def state_dict(self):
        state = {"net": self.net.state_dict(), "target": self.target.state_dict(),
                 "opt": self.opt.state_dict(), "sched": self.sched.state_dict(),
                 "updates": self.updates}
        if self.average is not None:
            state["average"] = self.average.state_dict()
        return state

    def load_state_dict(self, state):
        self.net.load_state_dict(state["net"])
        self.target.load_state_dict(state["target"])
        self.opt.load_state_dict(state["opt"])
        self.sched.load_state_dict(state["sched"])
        self.updates = state["updates"]
        if self.average is not None:
            self.average.load_state_dict(state["average"])


# ============================================================== the demonstration prior
# Not in the paper, nor in DHC: a large-margin loss (DQfD) asking Q to prefer the expert's
# moves (`--prior`), and `--demo-envs` environments that follow the expert. It is what makes
# the `cpu` recipe learn on a CPU budget (docs/experiments/ablation.md; docs/differences.md 19, 20).

def prior_loss(cfg: Config, q: torch.Tensor, obs: torch.Tensor, expert: torch.Tensor,
               mask: torch.Tensor) -> torch.Tensor:
    """The margin loss on the steps with a target, weighted by whether the agent sees another."""
    crowded = obs[:, :, 0].flatten(2).any(-1)                                 # (T, N)
    loss = margin_loss(q, expert, cfg.prior_margin)
    weight = torch.where(crowded, cfg.prior_crowded_weight, cfg.prior_weight)
    return (loss * weight * mask).sum() / mask.sum()


def margin_loss(q: torch.Tensor, approved: torch.Tensor, margin: float) -> torch.Tensor:
    """DQfD's large-margin loss (Hester et al. 2018, Eq. 2), for a set of
    approved actions: max_a [Q(a) + margin * (a not approved)] - max over
    approved Q. q (..., 5); approved (...) uint8 bit sets; 0 where unlabelled."""
    bits = (approved[..., None].long() >> torch.arange(q.shape[-1], device=q.device)) & 1
    good = bits.bool()
    best_good = q.masked_fill(~good, float("-inf")).max(-1).values
    best_any = (q + margin * (~good).float()).max(-1).values
    return torch.where(good.any(-1), best_any - best_good, torch.zeros_like(best_good))


# ============================================================== checkpoints

def initial_network(cfg: Config, device, init: bool = True) -> Network:
    """The run's network: fresh weights (torch's seed), or with `init`, those
    of the policy in cfg.init when it names one (same architecture)."""
    net = Network(cfg.model_config()).to(device)
    if init and cfg.init:
        try:
            source, _ = load_policy(cfg.init, check_config=lambda d: Config.from_dict(d).check(),
                                    expect=net.config)
        except ValueError as err:
            raise ValueError(f"--init {err}") from None
        net.load_state_dict(source.state_dict())
    return net


def pool_fingerprint(pool) -> list:
    """[(file name, sha1 of its instances)]: a resumed run must train on the same files."""
    import hashlib
    return [[name, hashlib.sha1(m.tobytes() + s.tobytes() + g.tobytes()).hexdigest()]
            for name, m, s, g in pool]


def training_pool(path) -> list:
    """The --train-files instances, each checked as an environment would be
    (obstacles, duplicate or unreachable starts and goals) before any work."""
    try:
        pool = instance_files(path)
    except (OSError, ValueError) as err:
        raise type(err)(f"--train-files {err}") from None
    for name, maps, starts, goals in pool:
        evaluate.make_envs(maps, starts, goals, 1, where=f"--train-files: {name}")
    return pool


# ============================================================== the loop

LAST_CHECKPOINT: dict = {}
"""Where this process last saved a checkpoint (path, updates, out): what Ctrl-C reports."""


def resume(run_dir, updates: int | None = None, progress: bool = True, echo=None) -> dict:
    """Continue the run in `run_dir` from its checkpoint, with its own config;
    `updates` may extend it."""
    out = Path(run_dir)
    if not str(run_dir) or not (out / "config.json").is_file():
        raise FileNotFoundError(f"--resume {str(run_dir)!r} is not a run folder (no config.json)")
    if not (out / "checkpoint.pt").exists():
        raise FileNotFoundError(f"{out} has no checkpoint.pt (stopped before its first); "
                                f"start it afresh with train.py --out {out} and its flags")
    try:
        saved = json.loads((out / "config.json").read_text())
    except ValueError as err:
        raise ValueError(f"{out / 'config.json'} is not valid JSON ({err})") from err
    cfg = Config.from_dict(saved).check()
    state = load_checkpoint(out / "checkpoint.pt")
    saved = dataclasses.asdict(Config.from_dict(state["config"]).check())
    diff = sorted(k for k, v in dataclasses.asdict(cfg).items()
                  if k != "updates" and saved.get(k) != v)
    if diff:
        raise ValueError(f"{out}/checkpoint.pt does not match the run's config.json in {diff}")
    made = state["learner"]["updates"] if isinstance(state.get("learner"), dict) else 0
    if isinstance(made, int) and cfg.updates < made and updates is None:
        raise ValueError(f"{out / 'config.json'} asks for {cfg.updates} updates, but its "
                         f"checkpoint has made {made}: config.json was edited; a run is "
                         "extended with --resume RUN --updates N, never by editing the file")
    if updates is not None and isinstance(made, int) and updates < made:
        raise ValueError(f"--updates {updates} is below the {made} updates {out} has made; a run "
                         "can be extended, never shortened")
    if updates is not None:
        cfg = dataclasses.replace(cfg, updates=updates)
    return train(cfg, out, progress=progress, echo=echo, _state=state)     # takes the lock


def checkpoint_bytes(cfg: Config, net: Network) -> int:
    """About twice the most a checkpoint of `cfg` takes (the new one is written beside the
    last): a full replay (views, hidden states) and the network four times (with Adam's)."""
    params = sum(p.numel() for p in net.parameters())
    per_step = 6 * 9 * 9 + 4 * cfg.hidden + 64
    return 2 * (cfg.buffer_agent_steps * per_step + 16 * params) + 10 ** 7


def train(cfg: Config | None = None, out=None, progress: bool = True, echo=None,
          _state=None) -> dict:
    """Run training; returns {"out": run folder, "counters": ..., "updates": ...,
    "curriculum": success per setting}. `echo` prints the log lines."""
    state, say = _state, echo or (tqdm.write if progress else print)
    cfg = (cfg or make_config()).check()    # every check before the run folder is touched:
    check_limits(dataclasses.asdict(cfg))     # sizes, seeds, agents a map can hold
    importlib.import_module("matplotlib.figure")   # the run's end draws curves.png with it
    torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    net = initial_network(cfg, device, init=state is None).set_precision(cfg.precision)
    run_folder.check_room(out if out is not None else "runs", checkpoint_bytes(cfg, net),
                          "a checkpoint of this run (twice, while it replaces the last)")
    pool = training_pool(cfg.train_files) if cfg.train_files else None
    learner, replay, curriculum = Learner(cfg, net, device), Replay(cfg), Curriculum(cfg, pool)
    counters = dict(env_steps=0, agent_steps=0, episodes=0, wall_s=0.0)
    if state is not None and pool and state.get("pool") != pool_fingerprint(pool):
        raise ValueError(f"--train-files {cfg.train_files}: the files differ from those the "
                         "checkpoint was trained on (names or contents); resume with those")
    try:
        if state is not None:
            learner.load_state_dict(state["learner"])
            replay.load_state_dict(state["replay"])
            curriculum.load_state_dict(state["curriculum"])
            counters = state["counters"]
            reschedule(learner.sched, cfg.lr, [int(f * cfg.updates) for f in cfg.lr_milestones])
        actor_net = Network(net.config).to(device).set_precision(cfg.precision)
        actor_net.load_state_dict(net.state_dict())
        actor_net.requires_grad_(False)
        actors = Actors(cfg, actor_net, curriculum, np.random.default_rng([cfg.seed, 1]), pool)
        if state is not None:
            actors.load_state_dict(state["actors"])         # after the fresh slots drew
            rng.bit_generator.state = state["numpy_rng"]
            torch.set_rng_state(state["torch_rng"])
    except (KeyError, TypeError, ValueError, IndexError, AttributeError, RuntimeError) as err:
        raise ValueError(f"{out}/checkpoint.pt has a malformed entry ({one_line(err)})") from None
    validation = evaluate.Validation(cfg) if cfg.eval_every else None
    val_pool = (pool_fingerprint([(name, *sets) for name, sets in validation.sets.items()])
                if validation and cfg.val_files else None)
    if state is not None and val_pool and state.get("val_files", val_pool) != val_pool:
        raise ValueError(f"--val-files {cfg.val_files}: the files differ from those the run "
                         "was validated on (names or contents): its log.csv would mix two "
                         "validation sets; resume with those")
    out = Path(out) if out is not None else run_folder.new_run_dir(   # runs/<preset>_<term>_...
        f"{cfg.preset}_{cfg.term}_a{cfg.alpha:g}_s{cfg.seed}_{time.strftime('%Y%m%d-%H%M%S')}")
    ours = not out.is_dir() or not any(out.iterdir())     # a folder of someone's files is
    with run_lock(out):                   # one lock for every run folder (run_folder.run_lock)
        if ours:                                          # trained in, never marked for clearing
            mark_run_dir(out)
        remove_stale_temporaries(out)
        write_text_atomic(out / "config.json", json.dumps(dataclasses.asdict(cfg), indent=1))
        fresh_log = state is None or not (out / "log.csv").is_file()
        if not fresh_log:
            run_folder.trim_log(out / "log.csv", learner.updates)
        log = run_folder.Log(out / "log.csv", run_folder.COLUMNS + (validation.columns() if validation
                                                                 else []), write_header=fresh_log)
        if state is not None:
            say(f"resumed {out} at update {learner.updates}")

        def checkpoint():
            save_atomic({"format": CHECKPOINT_FORMAT, "config": dataclasses.asdict(cfg),
                         "learner": learner.state_dict(), "replay": replay.state_dict(),
                         "curriculum": curriculum.state_dict(), "actors": actors.state_dict(),
                         "counters": counters, "numpy_rng": rng.bit_generator.state,
                         "pool": pool_fingerprint(pool) if pool else None,
                         "val_files": val_pool,
                         "torch_rng": torch.get_rng_state()},
                        out / "checkpoint.pt")
            save_atomic(policy_state(learner.policy, dataclasses.asdict(cfg), counters),
                        out / "policy.pt")
            LAST_CHECKPOINT.update(path=out / "checkpoint.pt", updates=learner.updates, out=out)

        bar = tqdm(total=cfg.updates, initial=learner.updates, disable=not progress,
                   desc=out.name, unit="upd", dynamic_ncols=True, file=sys.stdout)
        started = time.perf_counter()
        wall_at_start = counters["wall_s"]
        interval = dict(t=started, env_steps=counters["env_steps"], updates=learner.updates,
                        metrics=[], episodes=[])

        def collect(into, warm_up: bool = False):
            """Act until agent_steps_per_update agent-steps are in; finished episodes go `into`."""
            collected = 0
            while collected < cfg.agent_steps_per_update:
                n, finished = actors.step(into, warm_up=warm_up)
                collected += n
                counters["agent_steps"] += n
                counters["env_steps"] += cfg.num_envs
                counters["episodes"] += len(finished)
                interval["episodes"] += finished

        while replay.agent_steps < cfg.learning_starts:
            # random warm-up: an untrained net mostly stays; DHC's small epsilons teach little
            collect(replay, warm_up=cfg.random_warm_up)
        while learner.updates < cfg.updates:
            # Update u learns from the replay as it was before this round's episodes, which the
            # actors collect meanwhile with the weights before update u (actor_net): the same
            # order with or without the second thread, so the same results.
            pending = Pending()
            if cfg.overlap:
                acting = Worker(collect, pending)
                interval["metrics"].append(learner.update(replay, rng))
                acting.join()
            else:
                collect(pending)
                interval["metrics"].append(learner.update(replay, rng))
            for episode in pending:
                replay.add(episode)
            actor_net.load_state_dict(net.state_dict())
            counters["wall_s"] = wall_at_start + time.perf_counter() - started
            bar.update(1)
            if learner.updates % cfg.log_every == 0 or learner.updates == cfg.updates:
                row = summarize(interval, learner, curriculum, counters)
                if validation and (learner.updates % cfg.eval_every == 0
                                   or learner.updates == cfg.updates):
                    t0 = time.perf_counter()
                    row.update(validation(learner.policy))
                    row["val_s"] = time.perf_counter() - t0
                    counters["wall_s"] = wall_at_start + time.perf_counter() - started
                    row["wall_s"] = round(counters["wall_s"], 1)
                log.write(row, echo=say)
                bar.set_postfix(success=f"{row['success']:.2f}", largest=row["largest"],
                                **{f"val{n}": f"{row[f'val{n}_success']:.2f}"
                                   for n in run_folder.validation_agents(row)})
                interval = dict(t=time.perf_counter(), env_steps=counters["env_steps"],
                                updates=learner.updates, metrics=[], episodes=[])
            if learner.updates % cfg.checkpoint_every == 0:
                checkpoint()
        bar.close()
        checkpoint()
        if len(run_folder.read_log(out / "log.csv")["update"]):
            evaluate.plot_log(out / "log.csv", out / "curves.png")
        return dict(out=out, counters=counters, curriculum=curriculum.success(),
                    updates=learner.updates, preset=cfg.preset)


def summarize(interval: dict, learner: Learner, curriculum: Curriculum, counters: dict) -> dict:
    dt = max(time.perf_counter() - interval["t"], 1e-9)
    m, eps = interval["metrics"], interval["episodes"]
    mean = lambda xs: float(np.mean(xs)) if len(xs) else float("nan")  # noqa: E731
    largest = max(curriculum.unlocked, key=lambda s: (s[1], s[0]) if isinstance(s[1], int)
                  else (s[0], s[1]))
    label = lambda n, L: f"{n}x{L}" if isinstance(L, int) else f"{L}"  # noqa: E731 (a file)
    per_setting = " ".join(f"{label(n, L)}:{v:.2f}" for (n, L), v in sorted(
        curriculum.success().items(), key=lambda kv: (kv[0][1], kv[0][0])) if not math.isnan(v))
    return dict(update=learner.updates, env_steps=counters["env_steps"],
                agent_steps=counters["agent_steps"], episodes=counters["episodes"],
                wall_s=round(counters["wall_s"], 1),
                updates_per_s=(learner.updates - interval["updates"]) / dt,
                env_steps_per_s=(counters["env_steps"] - interval["env_steps"]) / dt,
                loss=mean([x["loss"] for x in m]), prior_loss=mean([x["prior"] for x in m]),
                q=mean([x["q"] for x in m]), lr=learner.opt.param_groups[0]["lr"],
                success=mean([e["success"] for e in eps if not e["demo"]]),
                raw_return=mean([e["raw_return"] for e in eps]),
                shaped_return=mean([e["shaped_return"] for e in eps]),
                episode_len=mean([e["steps"] for e in eps]),
                settings=len(curriculum.unlocked), largest=label(*largest),
                setting_success=per_setting)


def interrupted_line(out) -> str:
    """Ctrl-C's one line: the last checkpoint and how to go on from it."""
    last = LAST_CHECKPOINT
    if last:
        return (f"interrupted: the last checkpoint is {last['path']} (update {last['updates']}); "
                f"continue with: python train.py --resume {last['out']}")
    if out is not None and (Path(out) / "checkpoint.pt").is_file():
        return (f"interrupted before this run's first checkpoint; {out}/checkpoint.pt is the "
                f"earlier one; continue with: python train.py --resume {out}")
    return "interrupted before the first checkpoint: nothing to resume"


def main(argv=None):
    """The command line. Ctrl-C ends the process itself (os._exit, below) after its one
    line: call train() from code, not main()."""
    # Ctrl-C's handler even where the shell started us with SIGINT ignored (`nohup ... &`):
    # an experiment stops its train.py with SIGINT (experiments/runner.py)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    args, overrides = parse_args(argv)
    try:
        if args.resume is not None:
            result = resume(args.resume, overrides.get("updates"), progress=not args.no_progress)
        else:
            cfg = make_config(args.preset or "cpu", **overrides)
            check_new_run_dir(args.out)           # None: a new timestamped folder
            result = train(cfg, out=args.out, progress=not args.no_progress)  # takes the lock
    except KeyboardInterrupt:
        for thread in threading.enumerate():      # the actors finish their round first
            if isinstance(thread, Worker):        # (not tqdm's monitor: it never ends)
                threading.Thread.join(thread, timeout=120)   # not Worker.join: no re-raise
        print(interrupted_line(args.resume or args.out), file=sys.stderr, flush=True)
        try:
            sys.stdout.flush()
        except OSError:                           # stdout closed (| head): nothing to keep
            pass
        # Not sys.exit: an actor thread that has just returned may still be tearing down
        # torch's thread-local state, and the interpreter's exit beside it can abort the
        # process ("terminate called without an active exception"). The lock is released
        # and every file written whole by now; there is nothing left to clean up.
        os._exit(1)
    except (ValueError, OSError) as err:
        sys.exit(f"error: {err}")
    c = result["counters"]
    try:                                          # the run is done: a closed stdout ends quietly
        print(f"done: {result['updates']} updates, {c['env_steps']} env steps, "
              f"{c['episodes']} episodes in {c['wall_s'] / 60:.1f} min -> {result['out']}")
        print(f"policy: {result['out'] / 'policy.pt'}   evaluate: python evaluate.py "
              f"--checkpoint {result['out'] / 'policy.pt'}")
        if result["preset"] == "smoke":
            print("(smoke proves every piece runs, too short to learn: validation near 0 is "
                  "expected)", flush=True)
    except BrokenPipeError:
        quiet_broken_pipe()


if __name__ == "__main__":
    main()
