"""CoRS as a PettingZoo environment: the grid of env.py, the rewards of cors.py, behind
the `ParallelEnv` API that multi-agent RL code is written against.

    import env, interop
    obstacles, starts, goals = env.load_movingai("m.map", "m.scen", 8)   # or any instance
    par = interop.parallel_env(obstacles, starts, goals, term="max", alpha=0.1675)
    obs, infos = par.reset(seed=0)
    while par.agents:
        obs, rewards, terminations, truncations, infos = par.step(
            {a: par.action_space(a).sample() for a in par.agents})

Agents are `agent_0` ... in the instance's order; each observes DHC's 6x9x9 view
(env.GridEnv.observe: other agents, obstacles, four heuristic channels) as 0/1 int8, and
acts with env.ACTIONS (0 stay, 1 up, 2 down, 3 left, 4 right). Its reward is the shaped
one of cors.ShapedEnv (Eq. 1 with Eq. 5 for `term="max"`, Eq. 2 for "average"); with
`term="none"`, the plain Table I rewards. `infos[agent]` keeps the unshaped reward and
the term (None where the agent had no neighbour). The episode ends for every agent at
once, as in DHC: all on their goals at the same step (terminated) or `max_steps`
(truncated).

`pettingzoo.utils.parallel_to_aec(par)` makes it the turn-by-turn AEC API (both pass
pettingzoo's API tests, tests/test_interop.py).

Only pettingzoo and gymnasium (pure Python) are needed beside the project; POGEMA is not
(its pins clash with this repository's numpy): its conventions are followed instead, and
its metric names are evaluate.py's (docs/design.md §8).
"""
from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

import cors
import env


class CoRSParallelEnv(ParallelEnv):
    """One instance of the grid as a PettingZoo ParallelEnv (see the module's docstring)."""

    metadata = {"name": "cors_v0", "render_modes": ["rgb_array"], "is_parallelizable": True}

    def __init__(self, obstacles, starts, goals, term: str = "max",
                 alpha: float = cors.PAPER_ALPHA, max_steps: int = 256,
                 conflict: str = "paper", render_mode: str | None = None):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or one of "
                             f"{self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self._settings = dict(max_steps=max_steps, conflict=conflict)
        self._shaping = dict(term=term, alpha=alpha)
        self._grid = self._make(obstacles, starts, goals)
        n = self._grid.num_agents
        self.possible_agents = [f"agent_{i}" for i in range(n)]
        self.agents = []
        view = 2 * env.OBS_RADIUS + 1
        self._observation_spaces = {a: spaces.MultiBinary((env.OBS_CHANNELS, view, view))
                                    for a in self.possible_agents}
        self._action_spaces = {a: spaces.Discrete(len(env.ACTIONS))
                               for a in self.possible_agents}

    def _make(self, obstacles, starts, goals) -> cors.ShapedEnv:
        return cors.ShapedEnv(env.GridEnv(obstacles, starts, goals, **self._settings),
                              **self._shaping)

    def observation_space(self, agent):
        return self._observation_spaces[self._known(agent)]

    def action_space(self, agent):
        return self._action_spaces[self._known(agent)]

    def _known(self, agent) -> str:
        if agent not in self._action_spaces:
            raise ValueError(f"no agent {agent!r}: the agents are agent_0 ... "
                             f"agent_{len(self.possible_agents) - 1}")
        return agent

    def reset(self, seed: int | None = None, options: dict | None = None):
        """The episode from its start. `options={"instance": (obstacles, starts, goals)}`
        changes the instance (same agent count); `options={"size": S, "density": d}` draws
        one like the test sets' (env.random_instance) from `seed`. Other keys are ignored,
        as gymnasium environments do."""
        options, grid = options or {}, self._grid
        if "instance" in options:
            instance = options["instance"]
            if not isinstance(instance, (tuple, list)) or len(instance) != 3:
                raise ValueError("options['instance'] must be (obstacles, starts, goals), got "
                                 f"{type(instance).__name__}")
            grid = self._make(*instance)
        elif "size" in options:
            grid = self._make(*env.random_instance(
                np.random.default_rng(seed), options["size"], len(self.possible_agents),
                options.get("density", env.TESTSET_DENSITY)))
        if grid.num_agents != len(self.possible_agents):
            raise ValueError(f"options['instance'] has {grid.num_agents} agents; this "
                             f"environment was made for {len(self.possible_agents)}")
        self._grid = grid
        if seed is not None:
            for k, agent in enumerate(self.possible_agents):
                self._action_spaces[agent].seed(seed + k)
        obs, _ = self._grid.reset()
        self.agents = list(self.possible_agents)
        return self._by_agent(obs), {a: {} for a in self.agents}

    def step(self, actions: dict):
        if not self.agents:
            raise ValueError("the episode has ended: call reset() first")
        unknown = sorted(set(actions) - set(self.agents))
        missing = [a for a in self.agents if a not in actions]
        if unknown or missing:
            raise ValueError(f"actions must hold one action for each of {len(self.agents)} "
                             f"agents: " + (f"unknown {unknown}" if unknown
                                            else f"missing {missing[:3]}"))
        obs, rewards, terminated, truncated, info = self._grid.step(
            [actions[a] for a in self.possible_agents])
        agents = self.agents
        raw, term = info["raw_rewards"], info["term"]
        infos = {a: {"raw_reward": float(raw[i]),      # the term: None without a neighbour
                     "term": None if np.isnan(term[i]) else float(term[i]),
                     "collided": bool(info["collided"][i])} for i, a in enumerate(agents)}
        out = (self._by_agent(obs), {a: float(rewards[i]) for i, a in enumerate(agents)},
               {a: bool(terminated) for a in agents}, {a: bool(truncated) for a in agents},
               infos)
        if terminated or truncated:
            self.agents = []
        return out

    def _by_agent(self, obs) -> dict:
        return {a: obs[i].astype(np.int8) for i, a in enumerate(self.possible_agents)}

    def render(self):
        """With render_mode="rgb_array": env.render's picture as an (H, W, 3) uint8 array."""
        if self.render_mode is None:
            return None
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        fig = Figure(figsize=(4, 4))
        canvas = FigureCanvasAgg(fig)
        env.render(self._grid.env, fig.add_subplot())
        canvas.draw()
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    def close(self):
        pass


def parallel_env(obstacles, starts, goals, term: str = "max", alpha: float = cors.PAPER_ALPHA,
                 max_steps: int = 256, conflict: str = "paper",
                 render_mode: str | None = None) -> CoRSParallelEnv:
    """The instance (obstacles (H, W), starts and goals (n, 2) as (row, col)) as a
    PettingZoo ParallelEnv with CoRS-shaped rewards; `term` one of cors.TERMS."""
    return CoRSParallelEnv(obstacles, starts, goals, term=term, alpha=alpha,
                           max_steps=max_steps, conflict=conflict, render_mode=render_mode)
