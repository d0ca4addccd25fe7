"""Run folders and the files written into them: every file this project writes goes
through `replace_atomic` (a kill leaves the old file whole); a run folder is held by one
process at a time (`run_lock`), marked as the project's (`RUN_MARK`) and only then emptied
(`clear_run_dir`); the training log, log.csv, is written by `Log` and read by `read_log`.
The one-line messages every command ends with (`one_line`, `quiet_broken_pipe`) live here
too. docs/design.md §7 says what is checked and why.
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import os
import re
import shutil
import sys
from pathlib import Path

import numpy as np
import torch


# ============================================================== writing files

def check_output(path, inputs=(), what: str = "") -> Path:
    """PATH when a file may be written there: refused are a folder (or a name
    ending in /), a missing folder, something not a regular file, and one of
    `inputs` (the command's own input files). `what` names the flag."""
    text = str(path)
    path = Path(path)
    name = f"{what} {text}" if what else text
    if not text.strip():
        raise ValueError(f"{what or 'the output'} needs a file name, got an empty one")
    if text.endswith(("/", os.sep)) or path.is_dir():
        raise ValueError(f"{name}: is a folder, not a file name")
    if not path.parent.is_dir():
        raise ValueError(f"{name}: its folder {path.parent} does not exist")
    for source in inputs:
        if source and (Path(source).resolve() == path.resolve()
                       or path.exists() and Path(source).exists()
                       and os.path.samefile(source, path)):
            raise ValueError(f"{name}: is one of this command's own inputs ({source}); "
                             "choose another file name")
    if path.exists() and not path.is_file():
        raise ValueError(f"{name}: is not a regular file")
    return path


def replace_atomic(path, write, inputs=(), what: str = ""):
    """The one way this project writes a file: `write(tmp)` fills a .tmp file
    beside PATH (same suffix), which then replaces PATH; a kill or a failed
    write leaves the previous file intact and no .tmp behind. PATH is first
    checked by check_output."""
    path = check_output(path, inputs, what)
    tmp = path.with_name(path.name + ".tmp" + path.suffix)
    try:
        write(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except Exception as err:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        if isinstance(err, (OSError, RuntimeError, ValueError, TypeError)):
            raise OSError(f"cannot write {path} ({one_line(err)}); "
                          "the previous file there, if any, is unchanged") from err
        raise


def save_atomic(obj, path: Path):
    """torch.save through replace_atomic."""
    replace_atomic(path, lambda tmp: torch.save(obj, tmp))


def write_text_atomic(path, text: str, inputs=(), what: str = ""):
    """A text file (JSON, CSV) through replace_atomic."""
    replace_atomic(path, lambda tmp: Path(tmp).write_text(text), inputs, what)


def write_csv_atomic(path, fieldnames, rows, inputs=(), what: str = ""):
    """A CSV of dict rows (or of lists, for fieldnames=None) through replace_atomic."""
    text = io.StringIO()
    if fieldnames is None:
        csv.writer(text).writerows(rows)
    else:
        w = csv.DictWriter(text, fieldnames=list(fieldnames))
        w.writeheader()
        w.writerows(rows)
    write_text_atomic(path, text.getvalue(), inputs, what)


def merge_csv(path, rows: list, key) -> None:
    """The CSV at `path` with `rows` in: an old row whose `key(row)` one of `rows` has is
    replaced, every other old row stays (the columns are rows[0]'s)."""
    new = {key(r) for r in rows}
    with open(path) if Path(path).is_file() else io.StringIO() as f:
        old = [r for r in csv.DictReader(f) if key(r) not in new]
    write_csv_atomic(path, rows[0], old + rows)


def copy_atomic(source, path):
    """A copy of `source` through replace_atomic."""
    replace_atomic(path, lambda tmp: shutil.copyfile(source, tmp), [source])


def quiet_broken_pipe():
    """stdout closed by its reader (`| head`): end quietly with exit 1 (stdout pointed at
    /dev/null first, so the interpreter's last flush raises nothing)."""
    os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    sys.exit(1)


class OneLineParser(argparse.ArgumentParser):
    """argparse, its refusals one line (no usage block above them: --help shows it)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (--help shows the usage)\n")


def one_line(err: Exception, limit: int = 240) -> str:
    text = " ".join(str(err).split()) or type(err).__name__
    return text if len(text) <= limit else text[:limit - 3] + "..."


# ------------------------------------------------------------ run folders

RUN_FILES = ("config.json", "log.csv", "checkpoint.pt", "policy.pt")

RUN_MARK = ".cors-run"
"""the file every run folder this project makes holds (train.py's and clear_run_dir's): a
folder without it is never emptied"""


def check_room(out, need: int, what: str) -> None:
    """Refuse, before a run starts, a disk at `out` (or the first folder above it that is
    there) with less than `need` bytes free: what its end needs, said with its path."""
    where = Path(out).resolve()
    while not where.exists():
        where = where.parent
    free = shutil.disk_usage(where).free
    if free < need:
        raise OSError(f"{where}: {free / 1e6:.0f} MB free on its disk, and {what} needs about "
                      f"{need / 1e6:.0f} MB; free some room first (nothing was written)")


def new_run_dir(stem: str, parent="runs") -> Path:
    """PARENT/STEM, created here and by no one else (a suffix -2, -3, ... when two runs
    start in the same second)."""
    Path(parent).mkdir(exist_ok=True)
    for k in range(1, 1000):
        out = Path(parent) / (stem if k == 1 else f"{stem}-{k}")
        try:
            out.mkdir()
            return out
        except FileExistsError:
            continue
    raise OSError(f"cannot create a new folder {parent}/{stem}-N")


def check_new_run_dir(out, echo=print) -> None:
    """Refuse a folder that holds a run or anything of one (training there
    would overwrite it), except a run killed before its first checkpoint
    (config.json, perhaps log.csv, no checkpoint.pt or policy.pt): nothing
    of it can be resumed, so it is started afresh, saying so."""
    if out is None:
        return
    if not str(out) or Path(out).exists() and not Path(out).is_dir():
        raise ValueError(f"--out {str(out)!r} must name a folder")
    out = Path(out)
    found = [name for name in RUN_FILES if (out / name).exists()]
    resumable = {"checkpoint.pt", "policy.pt"} & set(found)
    if found and (out / "config.json").is_file() and not resumable:
        echo(f"{out}: a run stopped before its first checkpoint ({', '.join(found)}, no "
             "checkpoint.pt): starting it afresh")
    elif found:
        raise ValueError(f"{out} already holds a run ({', '.join(found)}); continue it with "
                         f"--resume {out}, or choose another --out")


def _lock_holder(lock: Path):
    """The live process id a RUN/.lock names; None when its process is gone.
    A lock that names no process id is refused with a line saying so."""
    try:
        text = lock.read_text().strip()
    except FileNotFoundError:
        return None
    except OSError as err:
        raise ValueError(f"{lock} cannot be read ({one_line(err)}); remove it if no run uses "
                         f"{lock.parent}") from None
    if not re.fullmatch(r"[1-9][0-9]{0,9}", text):
        raise ValueError(f"{lock} does not hold a process id (it holds {text[:40]!r}); remove "
                         f"it if no run uses {lock.parent}")
    try:
        os.kill(int(text), 0)
    except ProcessLookupError:
        return None
    except (OverflowError, ValueError):
        return None
    except PermissionError:
        pass                                    # alive, someone else's
    return int(text)


_HELD: set = set()       # run folders this process has locked


@contextlib.contextmanager
def run_lock(out):
    """RUN/.lock holding this process's id, created atomically with its content
    and removed at the end: a second process on the same run folder is
    refused (one lock for every run folder: train.train, its command line and
    the experiments that replace folders all take it). A lock left by a process
    that no longer exists is taken over; a lock this process already holds is
    entered again (a caller that holds it around train.train). Creates the folder, and
    removes it again when it is left empty (a refused run). None: no lock."""
    if out is None:
        yield
        return
    created = not Path(out).exists()
    Path(out).mkdir(parents=True, exist_ok=True)
    lock = Path(out) / ".lock"
    mine = str(os.getpid())
    key = Path(out).resolve()
    if key in _HELD:
        yield
        return
    staged = Path(out) / f".lock.{mine}.tmp"
    staged.write_text(mine)
    try:
        for _ in range(2):
            try:
                os.link(staged, lock)               # fails if a lock exists: no empty window
                break
            except FileExistsError:
                holder = _lock_holder(lock)
                if holder is None:                  # its process is gone: stale
                    with contextlib.suppress(OSError):
                        gone = lock.read_text().strip()
                        print(f"{lock}: its process {gone} is gone (killed?); taking the lock "
                              "over", file=sys.stderr)
                    lock.unlink(missing_ok=True)
                    continue
                raise ValueError(f"{out} is in use by another process ({holder}, its "
                                 f"{lock.name}); wait for it to end, or remove {lock} if it "
                                 "has") from None
        else:
            raise ValueError(f"cannot lock {out}")
    finally:
        staged.unlink(missing_ok=True)
    _HELD.add(key)
    try:
        yield
    finally:
        _HELD.discard(key)
        lock.unlink(missing_ok=True)
        if created and Path(out).is_dir() and all(p.name == RUN_MARK for p in Path(out).iterdir()):
            (Path(out) / RUN_MARK).unlink(missing_ok=True)       # a refused run leaves nothing
            Path(out).rmdir()


def clear_run_dir(out):
    """Empty the run folder `out` for a new run, under its lock: a folder a live
    process holds is refused, never touched, and so is a non-empty folder without
    RUN_MARK (not made by this project). Leaves the folder in place, empty but for
    its mark (train.py marks the folders it makes); a folder not there stays so."""
    out = Path(out)
    if out.is_symlink() or out.exists() and not out.is_dir():
        raise ValueError(f"{out} is not a folder (a file or a link): refusing to empty it")
    if out.is_dir() and not (out / RUN_MARK).is_file() \
            and any(item.name != ".lock" for item in out.iterdir()):
        raise ValueError(f"{out} was not made by this project (it has no {RUN_MARK} mark): "
                         "refusing to empty it; move it away or choose another name")
    with run_lock(out):
        mark_run_dir(out)
        for item in out.iterdir():
            if item.name in (".lock", RUN_MARK):
                continue
            if item.is_dir() and not item.is_symlink():
                shutil.rmtree(item)
            else:
                item.unlink()


def mark_run_dir(out) -> None:
    """Leave RUN_MARK in the run folder `out` (made by this project: clear_run_dir may empty it)."""
    mark = Path(out) / RUN_MARK
    if not mark.is_file():
        mark.write_text("a run folder of the CoRS repository (run_folder.RUN_MARK)\n")


def remove_stale_temporaries(folder):
    """*.tmp.* files that a write killed before its rename left in `folder`."""
    for item in Path(folder).glob("*.tmp*"):
        if item.is_file() and not item.name.startswith(".lock"):
            with contextlib.suppress(OSError):
                item.unlink()


# ============================================================== the training log (log.csv)

def validation_agents(names) -> list:
    """The keys of the val<key>_success columns among `names`: agent counts
    (ints), or the names of --val-files instance files."""
    keys = [k[3:-8] for k in names if k.startswith("val") and k.endswith("_success")]
    return [int(k) if k.isdigit() else k for k in keys]


def validation_label(key) -> str:
    """How a validation curve is called: '4 agents', or its instance file's name."""
    return f"{key} agents" if isinstance(key, int) else str(key)


COLUMNS = ["update", "env_steps", "agent_steps", "episodes", "wall_s", "updates_per_s",
           "env_steps_per_s", "loss", "prior_loss", "q", "lr", "success", "raw_return",
           "shaped_return", "episode_len", "settings", "largest", "setting_success", "val_s"]
"""`success` and the returns are the exploring actors' episodes on curriculum
settings; the validation columns (val<n>_success, val<n>_steps) follow these."""


class Log:
    """One aligned line per interval on stdout, the same row in log.csv."""

    WIDTHS = dict(update=7, env_steps=9, agent_steps=10, episodes=8, wall_s=7, updates_per_s=6,
                  env_steps_per_s=7, loss=8, prior_loss=7, q=7, lr=7, success=7, raw_return=8,
                  shaped_return=8, episode_len=6, settings=4, largest=7)
    LABELS = dict(agent_steps="ag_steps", updates_per_s="upd/s", env_steps_per_s="steps/s",
                  success="act_suc", raw_return="raw_ret", shaped_return="shp_ret",
                  episode_len="ep_len", settings="sets", prior_loss="prior")

    def __init__(self, path: Path, columns: list, write_header: bool):
        self.path, self.columns, self.printed = path, columns, False
        if write_header:
            write_csv_atomic(path, None, [columns])

    def write(self, row: dict, echo=print):
        with open(self.path, "a", newline="") as f:
            csv.writer(f).writerow([row.get(k, "") for k in self.columns])
        if not self.printed:
            echo(" ".join(self.LABELS.get(k, k).rjust(w) for k, w in self.WIDTHS.items())
                 + "  actors' success per setting (agents x size: last episodes)")
            self.printed = True
        fmt = lambda v: (f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}") if isinstance(v, float) \
            else str(v)  # noqa: E731
        echo(" ".join(fmt(row[k]).rjust(w) for k, w in self.WIDTHS.items()) + "  "
             + row["setting_success"])
        val = validation_agents(k for k in self.columns if k in row)
        if val:
            echo(" " * 8 + "validation, greedy policy: " + "  ".join(
                f"{validation_label(n)} {row[f'val{n}_success']:.2f} "
                f"({row[f'val{n}_steps']:.0f} steps)"
                for n in val) + f"  [{row['val_s']:.0f} s]")


def trim_log(path: Path, updates: int):
    """Keep the rows of log.csv up to `updates` (a resumed run logs the rest
    again), dropping a row torn by a kill mid-write."""
    text = path.read_text() if path.is_file() else ""
    rows = list(csv.reader(io.StringIO(text)))
    if rows and not text.endswith("\n"):
        rows.pop()
    header = rows[0] if rows else COLUMNS
    keep = [r for r in rows[1:] if len(r) == len(header) and r[0].isdigit()
            and int(r[0]) <= updates]
    write_csv_atomic(path, None, [header] + keep)


def read_json(path):
    """A results JSON file, a parse error naming the file (one of a study's many)."""
    try:
        return json.loads(Path(path).read_text())
    except (ValueError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not valid JSON ({one_line(err)}); cut short by a kill? "
                         "its command writes it again") from None


def read_log(path) -> dict:
    """log.csv as {column: np.ndarray}: numbers as floats (nan where a row
    has none, e.g. validation between two evaluations), text as strings."""
    try:
        with open(path) as f:
            reader = csv.DictReader(f)
            rows, names = list(reader), reader.fieldnames or []
    except (UnicodeDecodeError, csv.Error) as err:
        raise ValueError(f"{path}: not a log.csv ({one_line(err)})") from None
    torn = [i + 2 for i, r in enumerate(rows) if None in r or None in r.values()]
    if torn:
        raise ValueError(f"{path}: row {torn[0]} has {'more' if None in rows[torn[0] - 2] else 'fewer'}"
                         f" fields than the header (cut short by a kill? train.py --resume "
                         "trims a run's own log)")
    out = {}
    for k in names:
        vals = [r[k] for r in rows]
        try:
            out[k] = np.array([v if v != "" else "nan" for v in vals], dtype=float)
        except ValueError:
            out[k] = np.array(vals)
    return out
