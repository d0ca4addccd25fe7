"""The one way an experiment trains: `python train.py FLAGS` in a subprocess
(a fresh process per run, as a user would start it), its run folder under
runs/ (git-ignored), its log.csv copied into results/ so the numbers outlive
the folder."""
import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import model
import run_folder

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
SMALL_MAP_PRECISION = "float32"
"""the encoder's precision of every small-map run (small_iql, coop), in training and in
play: `--precision auto` is float32 on the AVX2 CPUs where their first runs ran, and a CPU
with native bf16 must not switch it (docs/differences.md 30)"""


OVERWRITE = False
"""set by `--overwrite` on any experiment command (`cli`): only then may a command replace a
result file that is already there; without it, it refuses before any work (`claim`)"""
PLAIN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}")


def plain_name(text, what: str = "--name") -> str:
    """`text` if it is a plain name (it becomes part of a file name), else a one-line refusal:
    no '/', no '..', nothing hidden, at most 64 characters."""
    if not isinstance(text, str) or not PLAIN_NAME.fullmatch(text) or ".." in text:
        raise ValueError(f"{what} {text!r} must be a plain name (letters, digits and . _ + -, "
                         "at most 64, not starting with . or -, no '..' or '/'): it becomes part "
                         "of a file name under runs/ and results/")
    return text


def _shown(path) -> str:
    path = Path(path)
    return str(path.relative_to(ROOT)) if path.is_absolute() and path.is_relative_to(ROOT) \
        else str(path)


def claim(*paths) -> None:
    """Refuse, before any work, a command that would replace a result file already there
    (a finished seed, a log, a stored policy), unless `--overwrite` was given."""
    there = [p for p in paths if Path(p).exists()]
    if there and not OVERWRITE:
        more = f" (and {len(there) - 1} more)" if len(there) > 1 else ""
        raise ValueError(f"{_shown(there[0])}{more} is already there: a command replaces a "
                         "result only when told to, add --overwrite")


def write_result(path, text: str) -> None:
    """Write a result file whole (atomically). Where it is already there with other content,
    refused unless `--overwrite`; the same content is a no-op."""
    path = Path(path)
    if path.is_file() and path.read_text() != text and not OVERWRITE:
        raise ValueError(f"{_shown(path)} is already there with other content: a command "
                         "replaces a result only when told to, add --overwrite")
    path.parent.mkdir(parents=True, exist_ok=True)
    run_folder.write_text_atomic(path, text)


def provenance(precision: str = SMALL_MAP_PRECISION) -> dict:
    """What a result file records of where it ran (issue 40): torch's CPU capability, native
    bf16, torch's version, the encoder's precision and the commit (with `+dirty` where the
    tree had uncommitted changes to tracked files)."""
    import torch
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                              text=True, timeout=30).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=ROOT, capture_output=True, text=True, timeout=30).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        head, dirty = "", ""
    return dict(cpu=torch.backends.cpu.get_cpu_capability(), native_bf16=model.native_bf16("cpu"),
                torch=torch.__version__, precision=precision,
                commit=(head or "unknown") + ("+dirty" if dirty else ""))


def small_map_policy(path):
    """A stored small-map policy (a Network in eval mode), its encoder at SMALL_MAP_PRECISION
    whatever the CPU."""
    return model.load_policy(path, precision=SMALL_MAP_PRECISION)[0]


def train_run(flags: list, out: Path, log_copy: Path, claims=()) -> Path:
    """Train with `flags` into the run folder `out` (emptied first, under its lock: a folder
    a live run holds is refused, never touched, and so is one the project did not make);
    copies its log.csv to `log_copy`. `log_copy` and `claims` (the result files the caller
    writes after the run) must not be there yet, unless --overwrite (`claim`), checked before
    anything is touched. Returns the run folder."""
    out, log_copy = Path(out), Path(log_copy)
    claim(log_copy, *claims)
    run_folder.clear_run_dir(out)
    cmd = [sys.executable, str(ROOT / "train.py"), *map(str, flags), "--out", str(out),
           "--no-progress"]
    print(" ".join(cmd[1:]), flush=True)
    child = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             text=True, preexec_fn=_die_with_parent)
    try:
        _, err = child.communicate()
    except BaseException:                 # Ctrl-C, SIGTERM (cli): the run stops with us
        child.send_signal(signal.SIGINT)  # train.py's own Ctrl-C: its lock freed, files whole
        try:
            child.wait(timeout=180)
        except subprocess.TimeoutExpired:
            child.kill()
        raise
    if child.returncode:
        last = err.strip().splitlines()[-1:] or ["(nothing on stderr)"]
        raise RuntimeError(f"train.py for {out} exited {child.returncode}: {last[0]}")
    log_copy.parent.mkdir(parents=True, exist_ok=True)
    run_folder.replace_atomic(log_copy, lambda tmp: shutil.copyfile(out / "log.csv", tmp))
    return out


def _die_with_parent():
    """In the child, before train.py starts: Linux sends it SIGINT (train.py's Ctrl-C, which
    frees its lock) when the experiment that started it dies, even by kill -9."""
    try:
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGINT)   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass                                                 # not Linux: the parent's handler


def _terminated(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


def cli(main):
    """`main(sys.argv[1:])`, with any refusal or failed step as one line on
    stderr and a non-zero exit, never a traceback. `--overwrite` anywhere is taken out
    and sets OVERWRITE."""
    global OVERWRITE
    signal.signal(signal.SIGTERM, _terminated)        # kill: as Ctrl-C, children stopped too
    argv = sys.argv[1:]
    OVERWRITE = "--overwrite" in argv
    try:
        main([a for a in argv if a != "--overwrite"])
    except KeyboardInterrupt:
        sys.exit("interrupted")
    except BrokenPipeError:
        run_folder.quiet_broken_pipe()
    except Exception as err:              # noqa: BLE001 -- every failure is one line
        if os.environ.get("CORS_TRACEBACK"):
            raise
        sys.exit(f"error: {run_folder.one_line(err)} (CORS_TRACEBACK=1 shows where)")


def usage(doc: str, argv: list, module: str, commands=None):
    """A module's help on stdout where none or --help was asked (exit 0); any other line it
    cannot read, one refusal naming its commands."""
    if not argv or argv[0] in ("-h", "--help"):
        print(doc.strip())
        sys.exit(0)
    known = f" ({', '.join(commands)})" if commands else ""
    raise ValueError(f"{' '.join(argv)[:80]!r} is not a command of {module}{known}; "
                     f"python -m {module} --help shows them")


def env_switch(name: str, default: bool = False) -> bool:
    """An on/off environment variable (CORS_NB_QUICK, ...) as a person would type it:
    1/true/yes/on or 0/false/no/off (any case); anything else is refused."""
    text = os.environ.get(name, "").strip().lower()
    if not text:
        return default
    if text in ("1", "true", "yes", "on"):
        return True
    if text in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"{name}={os.environ[name]!r}: use 1/true/yes/on or 0/false/no/off")


MAX_SEEDS, MAX_SEED = model.LIMITS["seeds"], model.LIMITS["study_seed"]
"""--seeds' bounds: a study runs tens of seeds; checked before a range is built"""


def seeds_arg(text: str, what: str = "--seeds") -> list:
    """'0-9' or '0,3,5' -> a list of distinct seeds, as --seeds takes them (bounded before
    a range is built: at most MAX_SEEDS, each <= MAX_SEED)."""
    try:
        ends = [int(x) for x in text.split("-")] if "-" in text else None
        listed = None if ends else [int(x) for x in text.split(",")]
    except ValueError:
        raise ValueError(f"{what} must look like 0-9 or 0,3,5, got {text!r}") from None
    if ends is not None and len(ends) != 2:
        raise ValueError(f"{what} must look like 0-9 or 0,3,5, got {text!r}")
    if ends and (ends[1] - ends[0] >= MAX_SEEDS or ends[1] > MAX_SEED) or listed and (
            len(listed) > MAX_SEEDS or max(listed) > MAX_SEED):
        raise ValueError(f"{what} {text!r}: at most {MAX_SEEDS} seeds, each <= {MAX_SEED}")
    seeds = list(range(ends[0], ends[1] + 1)) if ends else listed
    if not seeds or len(set(seeds)) < len(seeds) or min(seeds) < 0:
        raise ValueError(f"{what} {text!r}: need distinct seeds >= 0, low-high with low <= high")
    return seeds


def distinct(names: list, what: str = "arm") -> list:
    """`names` if none is named twice (a repeated arm would train twice), else a refusal."""
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"{what} {', '.join(twice)} named twice; name each once")
    return names


def no_arguments(argv: list, command: str) -> None:
    """Refuse what follows a command that takes no argument (it would be ignored)."""
    if argv:
        raise ValueError(f"`{command}` takes no argument, got {' '.join(argv)!r}")


def number_arg(what: str, text: str, kind):
    """`text` through one of evaluate's argparse types (`at_least`, `number`: the bounds of
    model.LIMITS, the one table) for a hand-written command line; a refusal is one line
    naming `what`."""
    try:
        return kind(text)
    except argparse.ArgumentTypeError as err:
        raise ValueError(f"{what}: {err}") from None


def take_option(argv: list, flag: str) -> tuple:
    """(the rest of argv, the value after `flag`) with both taken out: the value is None
    where `flag` is absent, '' where it ends argv (the caller says what it needed)."""
    if flag not in argv:
        return list(argv), None
    at = argv.index(flag)
    return list(argv[:at]) + list(argv[at + 2:]), argv[at + 1] if at + 1 < len(argv) else ""


def split_seeds(argv: list) -> tuple:
    """(names, seeds) from 'NAME [NAME ...] [--seeds 0-9]' (seed 0 without --seeds)."""
    names, value = take_option(argv, "--seeds")
    if value == "":
        raise ValueError("--seeds needs a value, e.g. 0-9")
    return names, [0] if value is None else seeds_arg(value)


def arms_by_seed(argv: list, arms, run) -> None:
    """'ARM [ARM ...] [--seeds 0-9]' -> run(arm, seed), seed by seed (every arm of a seed
    before the next), each arm one of `arms` and named once."""
    names, seeds = split_seeds(argv)
    distinct(names)
    if not names or any(n not in arms for n in names):
        raise ValueError(f"unknown or no arms {names}; choose from {list(arms)}")
    for seed in seeds:
        for arm in names:
            run(arm, seed)
