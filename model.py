"""The DHC network (Ma et al. 2021), which CoRS keeps unchanged (paper §V).

Per agent: a conv encoder of its 6 x 9 x 9 view, a GRU cell carrying memory
across steps, two rounds of multi-head attention over itself and its (at
most 2) nearest visible agents, each round folded back into the hidden
state by a second GRU cell, and a dueling Q head over the 5 actions.

Agents are one flat axis N (every agent of every environment in a batch);
communication is given as indices into that axis, so environments of
different sizes share one forward pass and never see each other.
Shape legend (the same letters in every file): T time steps, N agents
(flat over a batch), C channels, D hidden size, K = 1 + comm_agents
listening sources, k = comm_agents.

The policy file: `policy_state` is what train.py saves as policy.pt beside
its checkpoint.pt; `load_checkpoint` reads either with torch's weights-only
unpickler and `load_policy` rebuilds the network from one.
"""
from __future__ import annotations

import dataclasses
import os
import pickle
import re
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

import cors
import env
from run_folder import one_line

NUM_ACTIONS = 5


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Sizes of the DHC network; the defaults are the paper's."""

    channels: int = 128
    """C: width of the conv encoder"""
    hidden: int = 256
    """H: GRU hidden size"""
    heads: int = 2
    head_dim: int = 64
    """per-head size of the attention, also the size of its output (DHC)"""
    comm_rounds: int = 2
    comm_agents: int = 2
    """an agent listens to at most this many nearest agents in its view"""
    obs_radius: int = 4
    obs_channels: int = 6


PAPER = ModelConfig()
SMALL = ModelConfig(channels=32, hidden=64)

PRECISIONS = ("auto", "float32", "bf16")
LEGACY_MODEL_KEYS = ("bf16_encoder",)
"""model_config keys of older policy files, read and ignored: the encoder's precision
is chosen where the network runs (`resolve_precision`), not stored with its weights"""


def native_bf16(device="cpu") -> bool:
    """Whether `device` runs bfloat16 matrix work in hardware: on CPU, AVX512-BF16 or AMX
    (torch's AVX512 kernels in use, not capped by ATEN_CPU_CAPABILITY / ONEDNN_MAX_CPU_ISA);
    on CUDA, torch.cuda.is_bf16_supported(). Elsewhere oneDNN emulates it, ~10x slower
    than float32 (docs/experiments/speed.md)."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    if device.type != "cpu" or torch.backends.cpu.get_cpu_capability() != "AVX512":
        return False
    isa = os.environ.get("ONEDNN_MAX_CPU_ISA", "ALL").upper()
    if isa != "ALL" and not isa.startswith(("AVX512_CORE_BF16", "AVX512_CORE_AMX", "AVX10")):
        return False
    hw = getattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)()
    return bool(hw or getattr(torch.cpu, "_is_amx_tile_supported", lambda: False)())


def resolve_precision(choice: str = "auto", device="cpu") -> str:
    """"float32" or "bf16" for the conv encoder: `auto` takes bf16 only where it is native."""
    if choice not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {choice!r}")
    if choice == "auto":
        return "bf16" if native_bf16(device) else "float32"
    return choice


def cpu_description() -> str:
    """What a speed figure was measured on: torch's CPU capability and native bf16."""
    return (f"{torch.backends.cpu.get_cpu_capability()}, native bf16: "
            f"{'yes' if native_bf16('cpu') else 'no'}")


class ResBlock(nn.Module):
    def __init__(self, channels: int):
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)

    def forward(self, x):
        y = self.conv2(F.relu(self.conv1(x), inplace=True))   # in place: fewer copies
        return F.relu(y.add_(x), inplace=True)


class Network(nn.Module):
    def __init__(self, config: ModelConfig = PAPER):
        super().__init__()
        self.config = c = config
        self.precision = "float32"      # of the encoder; set_precision, never the policy file
        view = 2 * c.obs_radius + 1
        self.latent = 16 * (view - 2) ** 2              # 16 * 7 * 7 = 784 for radius 4
        self.encoder = nn.Sequential(
            nn.Conv2d(c.obs_channels, c.channels, 3), nn.ReLU(inplace=True),   # 9x9 -> 7x7
            ResBlock(c.channels), ResBlock(c.channels), ResBlock(c.channels),
            nn.Conv2d(c.channels, 16, 1), nn.ReLU(inplace=True),
            nn.Flatten(),
        ).to(memory_format=torch.channels_last)
        self.recurrent = nn.GRUCell(self.latent, c.hidden)
        inner = c.heads * c.head_dim
        self.query = nn.Linear(c.hidden, inner)
        self.key = nn.Linear(c.hidden, inner)
        self.value = nn.Linear(c.hidden, inner)
        self.attn_out = nn.Linear(inner, c.head_dim, bias=False)
        self.comm_update = nn.GRUCell(c.head_dim, c.hidden)
        self.advantage = nn.Linear(c.hidden, NUM_ACTIONS)
        self.state_value = nn.Linear(c.hidden, 1)

    def set_precision(self, choice: str = "auto") -> "Network":
        """The encoder's precision on this network's device: float32, bf16
        (autocast; the recurrent core and Q head stay float32, where 0.005
        reward gaps live) or auto (bf16 only where native)."""
        self.precision = resolve_precision(choice, self.advantage.weight.device)
        return self

    def encode(self, obs: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
        """(N, 6, 9, 9) -> (N, 784) float32; where `valid` (N,) is False
        (padding) the encoder is skipped and the latent is 0."""
        if valid is not None and not bool(valid.all()):
            latent = obs.new_zeros(len(obs), self.latent)
            latent[valid] = self.encode(obs[valid])
            return latent
        obs = obs.contiguous(memory_format=torch.channels_last)  # 1.3x faster convs on CPU
        with torch.autocast(obs.device.type, torch.bfloat16, enabled=self.precision == "bf16"):
            return self.encoder(obs).float()

    def initial_hidden(self, n: int) -> torch.Tensor:
        return torch.zeros(n, self.config.hidden, device=self.advantage.weight.device)

    def communicate(self, h: torch.Tensor, comm: torch.Tensor) -> torch.Tensor:
        """h (N, D); comm (N, k) indices into N of each agent's listeners'
        sources, -1 for none. Agents with no one to listen to keep h."""
        c = self.config
        N = h.shape[0]
        talks = (comm >= 0).any(1)
        if not talks.any():
            return h
        sources = torch.cat([torch.arange(N, device=h.device)[:, None], comm], 1)  # (N, K)
        valid = sources >= 0
        sources = sources.clamp(min=0)
        for _ in range(c.comm_rounds):                      # the same weights each round (DHC)
            q = self.query(h).view(N, 1, c.heads, c.head_dim)                      # (N, 1, h, d)
            k = self.key(h)[sources].view(N, -1, c.heads, c.head_dim)              # (N, K, h, d)
            v = self.value(h)[sources].view(N, -1, c.heads, c.head_dim)
            score = (q * k).sum(-1) / c.head_dim ** 0.5                            # (N, K, h)
            score = score.masked_fill(~valid[..., None], float("-inf"))
            weight = score.softmax(1)
            context = (weight[..., None] * v).sum(1).reshape(N, -1)                # (N, h*d)
            updated = self.comm_update(self.attn_out(context), h)
            h = torch.where(talks[:, None], updated, h)
        return h

    def q_values(self, h: torch.Tensor) -> torch.Tensor:
        adv = self.advantage(h)
        return self.state_value(h) + adv - adv.mean(-1, keepdim=True)             # dueling

    def core(self, latent, hidden, comm):
        """One step after the encoder: returns (q (N, 5), new hidden (N, D))."""
        h = self.recurrent(latent, hidden)
        h = self.communicate(h, comm)
        return self.q_values(h), h

    def step(self, obs, hidden, comm):
        """Acting: obs (N, 6, 9, 9), hidden (N, D), comm (N, k) -> (q, hidden)."""
        return self.core(self.encode(obs), hidden, comm)

    def sequence(self, obs, hidden, comm, valid=None):
        """Learning: obs (T, N, 6, 9, 9), hidden (N, D) at t = 0, comm (T, N, k)
        -> (q (T, N, 5), hidden after the last step). The same computation as
        T calls of `step`; where `valid` (T, N) is False (padding) the hidden
        state is carried through unchanged."""
        T, N = obs.shape[:2]
        if T == 0:
            return obs.new_zeros(0, N, NUM_ACTIONS), hidden
        flat_valid = None if valid is None else valid.flatten()
        latent = self.encode(obs.flatten(0, 1), flat_valid).view(T, N, -1)  # all T at once
        qs = []
        for t, step_latent in enumerate(latent.unbind(0)):  # unbind: one backward, not T
            q, h = self.core(step_latent, hidden, comm[t])
            hidden = h if valid is None else torch.where(valid[t, :, None], h, hidden)
            qs.append(q)
        return torch.stack(qs), hidden


def comm_neighbours(positions, k: int = 2, radius: int = 4) -> np.ndarray:
    """(..., n, k) int64: each agent's k nearest other agents (Euclidean,
    ties by index) inside its field of view (Chebyshev distance <= radius),
    -1 where fewer are in view. positions (..., n, 2)."""
    pos = np.asarray(positions, dtype=np.int64)
    n = pos.shape[-2]
    diff = pos[..., :, None, :] - pos[..., None, :, :]                          # (..., n, n, 2)
    seen = (np.abs(diff) <= radius).all(-1) & ~np.eye(n, dtype=bool)
    dist = np.where(seen, (diff ** 2).sum(-1), np.iinfo(np.int64).max)
    k_eff = min(k, max(n - 1, 0))
    order = np.argsort(dist, axis=-1, kind="stable")[..., :k_eff]
    near = np.take_along_axis(seen, order, axis=-1)
    out = np.full(pos.shape[:-1] + (k,), -1, dtype=np.int64)
    out[..., :k_eff] = np.where(near, order, -1)
    return out


def comm_mask(positions, k: int = 2, radius: int = 4) -> np.ndarray:
    """(n, n) bool: row i marks the agents that agent i listens to."""
    near = comm_neighbours(positions, k, radius)
    n = near.shape[0]
    mask = np.zeros((n, n), dtype=bool)
    rows, cols = np.nonzero(near >= 0)
    mask[rows, near[rows, cols]] = True
    return mask


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


# ============================================================== the policy file

CHECKPOINT_FORMAT = "cors-checkpoint-1"
POLICY_FORMAT = "cors-policy-1"


def policy_state(net: Network, config: dict, counters: dict) -> dict:
    """policy.pt: the weights, their ModelConfig, the training config (a dict)."""
    return {"format": POLICY_FORMAT, "model_config": dataclasses.asdict(net.config),
            "model": net.state_dict(), "config": config, "counters": counters}


# Sizes above these refuse with a line instead of a MemoryError or a crash: the one table of
# bounds, for the config, for loaded checkpoints and for every command line's counts
# (evaluate.at_least names an entry).
LIMITS = dict(threads=4 * (os.cpu_count() or 1), channels=1024, hidden=4096, batch_size=16384,
              val_size=1024, max_size=1024, start_size=1024, val_instances=10_000, num_envs=4096,
              seq_len=4096, burn_in=4096, episode_steps=100_000, buffer_agent_steps=10 ** 8,
              agent_steps_per_update=10 ** 7, unlock_window=10 ** 6, max_agents=4096,
              start_agents=4096, n_step=4096, val_steps=100_000, updates=10 ** 9,
              target_every=10 ** 9, size_step=1024, actor_escape=100_000, log_every=10 ** 9,
              checkpoint_every=10 ** 9, eval_every=10 ** 9,
              instances=100_000, reps=1000, iterations=1000, seed=2 ** 63 - 1,
              seeds=1000, study_seed=10 ** 6, heads=64, head_dim=1024, comm_rounds=64,
              comm_agents=64)
VALIDATION_CELLS = 10 ** 8
"""validation holds val_instances x len(val_agents) maps of val_size^2 cells at once"""


def check_limits(values: dict):
    """Each LIMITS entry of `values` (a config as a dict) against its bound;
    seeds must fit torch's 64 bits; agents must fit the maps (2 free cells
    each: --max-agents on a --start-size map at the densest density, 0.5,
    --val-agents on a --val-size map at the test density, 0.3)."""
    bounds = {**LIMITS, "val_seed": LIMITS["seed"]}
    for name, bound in bounds.items():
        value = values.get(name)
        if isinstance(value, (int, float)) and value > bound:
            raise ValueError(f"--{name.replace('_', '-')} must be <= {bound} on this machine, "
                             f"got {value}")
    cells = (values.get("val_instances", 0) * len(values.get("val_agents") or ())
             * values.get("val_size", 0) ** 2)
    if not values.get("val_files") and cells > VALIDATION_CELLS:
        raise ValueError(f"validation would hold {cells:.3g} cells (--val-instances "
                         f"{values.get('val_instances')} x {len(values.get('val_agents'))} "
                         f"agent counts x --val-size {values.get('val_size')}^2); at most "
                         f"{VALIDATION_CELLS:.0e} on this machine")
    for name in ("val_agents", "crowd_agents"):
        if any(v > LIMITS["max_agents"] for v in values.get(name) or ()):
            raise ValueError(f"--{name.replace('_', '-')} must be counts <= {LIMITS['max_agents']}")
    density = values.get("density", -1)
    for agents, size, dense in (("max_agents", "start_size", 0.5 if density < 0 else density),
                                ("val_agents", "val_size", 0.3)):
        n, L = max(np.atleast_1d(values.get(agents, 1))), values.get(size, 1024)
        if 2 * n > L * L * (1 - dense):
            raise ValueError(f"--{agents.replace('_', '-')} {n}: {n} agents need {2 * n} free "
                             f"cells; a --{size.replace('_', '-')} {L} map at density {dense:g} "
                             f"has about {int(L * L * (1 - dense))}")


# ------------------------------------------------------------ loading

def _numpy_globals() -> list:
    """The numpy names a checkpoint's arrays and rng state unpickle through:
    ndarray and the numeric dtypes, none that can run code."""
    try:
        from numpy._core import multiarray
    except ImportError:  # numpy 1.x
        from numpy.core import multiarray
    numeric = np.typecodes["AllInteger"] + np.typecodes["AllFloat"] + "?"
    dtypes = {type(np.dtype(c)) for c in numeric}
    return [multiarray._reconstruct, multiarray.scalar, np.ndarray, np.dtype, *dtypes]


_REFUSED = (r"GLOBAL (\S+) was not an allowed", r"unsupported GLOBAL (\S+?)\.? whose module",
            r"but got <class '([^']+)'>", r"Unsupported operand (\S+)", r"(Unsupported class \S+)")
ALLOWED = "only tensors, numeric numpy arrays and plain values are allowed"


def _refusal(err: Exception) -> str:
    """Why torch's weights-only unpickler stopped, without torch's advice."""
    text = str(err)
    for pattern in _REFUSED:
        found = re.search(pattern, text)
        if found:
            return (f"pickle opcode {found[1]} (a plain pickle, not a torch file)"
                    if "operand" in pattern else found[1])
    reason = text.split("trusted source.")[-1]
    reason = re.sub(r"Check the documentation of torch.load.*", "", reason, flags=re.S)
    return one_line(re.sub(r".*WeightsUnpickler error:", "", reason, flags=re.S)) or "an unknown"


def regular_file(path, what: str = "") -> Path:
    """PATH when it is a regular file; a FIFO, a folder or a device is refused
    before it is opened (a FIFO would block)."""
    path = Path(path)
    name = f"{what} {path}" if what else str(path)
    if not path.exists():
        raise FileNotFoundError(f"{name}: no such file")
    if not path.is_file():
        raise ValueError(f"{name}: is not a regular file")
    return path


def _tensors(value):
    """Every tensor and float array in a nested state."""
    if isinstance(value, torch.Tensor) or isinstance(value, np.ndarray):
        yield value
    elif isinstance(value, dict):
        for v in value.values():
            yield from _tensors(v)
    elif isinstance(value, (list, tuple)):
        for v in value:
            yield from _tensors(v)


# entry -> the type it must have, per format
SCHEMA = {
    CHECKPOINT_FORMAT: dict(config=dict, learner=dict, replay=dict, curriculum=dict, actors=dict,
                            counters=dict, numpy_rng=dict, torch_rng=torch.Tensor),
    POLICY_FORMAT: dict(config=dict, model_config=dict, model=dict, counters=dict),
}
LEARNER = dict(net=dict, target=dict, opt=dict, sched=dict, updates=int)
COUNTERS = dict(env_steps=int, agent_steps=int, episodes=int, wall_s=(int, float))


def _check_entries(path, state: dict, schema: dict, where: str = ""):
    for key, kind in schema.items():
        if key not in state:
            raise ValueError(f"{path} lacks the entry {where}{key!r}")
        if not isinstance(state[key], kind) or isinstance(state[key], bool):
            raise ValueError(f"{path}: its entry {where}{key!r} is a {type(state[key]).__name__}, "
                             f"not a {getattr(kind, '__name__', 'number')}")


def _check_schema(path, state: dict):
    fmt = state["format"]
    _check_entries(path, state, SCHEMA[fmt])
    weights = [state["model"]] if fmt == POLICY_FORMAT else []
    if fmt == CHECKPOINT_FORMAT:
        _check_entries(path, state["counters"], COUNTERS, "counters.")
        _check_entries(path, state["learner"], LEARNER, "learner.")
        weights = [state["learner"]["net"], state["learner"]["target"]]
        if "average" in state["learner"]:                  # --ema
            weights.append(state["learner"]["average"])
        for key, kind in (("episodes", list), ("priority", np.ndarray)):
            _check_entries(path, state["replay"], {key: kind}, "replay.")
        _check_entries(path, state["actors"], {"slots": list}, "actors.")
        _check_entries(path, state["curriculum"], {"unlocked": list, "history": dict},
                       "curriculum.")
        try:
            np.random.default_rng().bit_generator.state = state["numpy_rng"]
            torch.Generator().set_state(state["torch_rng"])
        except (TypeError, ValueError, KeyError, RuntimeError) as err:
            raise ValueError(f"{path}: its random state is malformed ({one_line(err)})") from None
    for w in weights:
        if not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in w.items()):
            raise ValueError(f"{path}: its weights are not a dict of named tensors")
    for x in _tensors(weights + [state.get("replay", {}).get("priority")]):
        if (x.dtype.kind if isinstance(x, np.ndarray) else "f" * x.is_floating_point()) == "f" \
                and not bool(np.isfinite(np.asarray(x, dtype=float)).all()
                             if isinstance(x, np.ndarray) else torch.isfinite(x).all()):
            raise ValueError(f"{path}: its weights hold non-finite values (nan or inf): "
                             "the run that wrote it diverged")


def _memory_bytes() -> int:
    """This machine's physical memory (64 GB where the system does not say)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 64 * 10 ** 9


def load_checkpoint(path, expect_format: str | None = CHECKPOINT_FORMAT) -> dict:
    """A checkpoint or (`expect_format=None`) either file, with a one-line
    error for anything else. Loaded with torch's weights-only unpickler and
    only the numeric numpy names: a file that asks for anything else (code)
    is refused, never unpickled further; then its entries are checked against
    its format's schema and its weights must be finite."""
    path = regular_file(path)
    size, memory = path.stat().st_size, _memory_bytes()
    if size > memory // 2:
        raise ValueError(f"{path}: {size / 1e9:.1f} GB, more than half of this machine's "
                         f"{memory / 1e9:.1f} GB of memory: refused before it is read")
    try:
        with torch.serialization.safe_globals(_numpy_globals()), warnings.catch_warnings():
            warnings.simplefilter("ignore")   # torch's notes on a foreign pickle: one line only
            state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        raise ValueError(f"{path} is refused: it asks to load {_refusal(err)}; {ALLOWED}") from None
    except Exception as err:
        raise ValueError(f"{path} is corrupted or not a torch checkpoint "
                         f"({_refusal(err)})") from None
    formats = {expect_format} if expect_format else {CHECKPOINT_FORMAT, POLICY_FORMAT}
    if not isinstance(state, dict) or state.get("format") not in formats:
        raise ValueError(f"{path} is not a {' or '.join(sorted(formats))} file of this project")
    _check_schema(path, state)
    return state


def check_run_config(path, config: dict):
    """The few config entries evaluate.py reads (config.Config.check does the rest)."""
    term, alpha = config.get("term", "max"), config.get("alpha", 0.0)
    if term not in cors.TERMS:
        raise ValueError(f"{path}: its config's term must be one of {cors.TERMS}, got {term!r}")
    if (not isinstance(alpha, (int, float)) or isinstance(alpha, bool)
            or not 0 <= alpha <= 1):
        raise ValueError(f"{path}: its config's alpha must be a number in [0, 1], got {alpha!r}")


def _declared_network(path, model_config: dict, expect: ModelConfig | None,
                      complete: bool = True) -> ModelConfig:
    """A file's model config as a ModelConfig, within LIMITS, reading env's view and equal
    to `expect` where given; else one line naming the file and the field. `complete`: every
    field given (a policy file's model_config; a checkpoint's config holds only the sizes a
    run sets, the rest are the defaults)."""
    fields = [f.name for f in dataclasses.fields(ModelConfig)]
    try:
        check_limits(model_config)
        for k, v in model_config.items():
            if k not in fields or not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise TypeError(f"model_config[{k!r}] = {v!r}")
        missing = sorted(set(fields) - set(model_config))
        if missing and complete:
            raise TypeError(f"model_config lacks {', '.join(missing)}")
        declared = ModelConfig(**model_config)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{path}: its model config is refused ({one_line(err)})") from None
    for name, need in (("obs_radius", env.OBS_RADIUS), ("obs_channels", env.OBS_CHANNELS)):
        if getattr(declared, name) != need:
            raise ValueError(f"{path}: its model_config.{name} is {getattr(declared, name)}, "
                             f"but the environment's view has {need} (env.OBS_RADIUS, "
                             "OBS_CHANNELS): its network cannot read these observations")
    if expect is not None and declared != expect:
        diff = [f"{f} {getattr(declared, f)} (this run: {getattr(expect, f)})" for f in fields
                if getattr(declared, f) != getattr(expect, f)]
        raise ValueError(f"{path}: its network differs from this run's: model_config."
                         + ", ".join(diff))
    return declared


def _check_shapes(path, weights: dict, declared: ModelConfig) -> None:
    """The file's weights against the shapes its declared network has (built on torch's meta
    device: no memory), naming the first weight that differs."""
    with torch.device("meta"):
        shapes = {k: tuple(v.shape) for k, v in Network(declared).state_dict().items()}
    odd = ([f"missing {k}" for k in sorted(set(shapes) - set(weights))]
           + [f"unexpected {k}" for k in sorted(set(weights) - set(shapes))])
    if odd:
        more = f" and {len(odd) - 1} more" if len(odd) > 1 else ""
        raise ValueError(f"{path}: its weights do not fit its own model config ({odd[0]}{more})")
    for k, shape in shapes.items():
        if not weights[k].is_floating_point():
            raise ValueError(f"{path}: its weight {k} is {weights[k].dtype}, not a float tensor")
        if tuple(weights[k].shape) != shape:
            raise ValueError(f"{path}: its weight {k} has shape {tuple(weights[k].shape)}, but "
                             f"its model config ({declared}) needs {shape}")


def load_policy(path, device="cpu", check_config=None, precision: str = "auto",
                expect: ModelConfig | None = None) -> tuple:
    """(Network in eval mode, the training config it was saved with, a dict)
    from policy.pt or checkpoint.pt; config.Config.from_dict makes it a Config.
    The encoder runs at `precision` (resolve_precision), whatever the file was trained at.
    Its config is checked by `check_config(config)` when given (train passes
    Config.from_dict(...).check), else by check_run_config. Its declared network is checked
    before any weight is built: against model.LIMITS, the environment's view, `expect` (the
    network this run needs, where given) and the shapes of its own weights."""
    state = load_checkpoint(path, expect_format=None)
    config = state["config"]
    if state["format"] == POLICY_FORMAT:
        weights, model_config = state["model"], dict(state["model_config"])
        for key in LEGACY_MODEL_KEYS:
            model_config.pop(key, None)
    else:
        names = {f.name for f in dataclasses.fields(ModelConfig)}
        # with --ema the run's policy is the average (what validation played, policy.pt holds)
        weights = state["learner"].get("average", state["learner"]["net"])
        model_config = {k: v for k, v in config.items() if k in names}
    try:
        (check_config or (lambda c: check_run_config(path, c)))(config)
    except (ValueError, TypeError) as err:
        raise ValueError(f"{path}: its stored config is refused ({one_line(err)})") from None
    declared = _declared_network(path, model_config, expect, state["format"] == POLICY_FORMAT)
    _check_shapes(path, weights, declared)
    net = Network(declared)
    try:
        net.load_state_dict(weights)
    except (TypeError, RuntimeError, KeyError, ValueError) as err:
        raise ValueError(f"{path}: its weights do not fit its own model config "
                         f"({one_line(err)})") from None
    return net.to(device).eval().set_precision(precision), config


def resolve_device(name: str) -> torch.device:
    """cpu, cuda, cuda:N, or auto (cuda when present); cuda without a device is refused."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"--device {name} asked for, but torch sees no CUDA device")
    return torch.device(name)
