"""Run directories: the one module that reads and writes them.

A run directory holds::

    config.json      resolved algorithm / scenario / trainer config, package versions, config hash
    metrics.jsonl    append-only, one row per update ("kind": "update") and per evaluation ("eval")
    checkpoints/     ckpt_<update>.pt: everything needed to continue exactly (written atomically)
    DONE             written when the requested steps are reached
    .lock            held (flock) by the one process training in it; the kernel releases it on exit

A shipped ("slim") policy is a folder with config.json and policy.pt only. The trainer, eval,
render, export, the matrix and analysis all go through :class:`RunDir`, so they share one lock,
one log repair, one checkpoint format and one fallback: the newest checkpoint that loads, a
corrupt newer one skipped with a warning. Nothing here follows a symbolic link for writing: every
write is reached through :mod:`fleetbench.common.files` (no link below the folder the user named).

torch is imported only where checkpoints are read or written, so analysis stays light.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import pickle
import sys
from pathlib import Path
from typing import Callable

from . import ConfigError, atomic_write, atomic_write_bytes, atomic_write_text, files

#: The sections of config.json that make a run what it is (its ``config_hash``), and the trainer
#: fields that do not change what is learned (a resume may change them; ``eval_min_steps`` changes
#: how often a short run logs an evaluation, never what it learns).
CONFIG_SECTIONS = ("algo", "scenario", "seed", "algo_config", "env_overrides", "scenario_config", "trainer_config")
NON_SEMANTIC = ("torch_threads", "tensorboard", "csv", "checkpoint_every", "eval_min_steps")


#: config.json's fields and their kinds (what every reader relies on); others are free-form.
_CONFIG_KINDS = {"algo": str, "scenario": str, "seed": int, "algo_config": dict, "env_overrides": dict,
                 "scenario_config": dict, "trainer_config": dict, "config_hash": str, "versions": dict,
                 "steps_per_update": int, "traits": dict, "device": str, "cpu": dict}
MAX_DEPTH = 16  # a config.json is 3 deep; json.loads itself accepts ~1,000 before a RecursionError


def config_problem(meta: dict) -> str | None:
    """What is wrong with a config.json's structure (None: nothing): the fields readers use, where
    present, of their kinds (a reader that needs an absent one says so: analysis skips another
    tool's config.json with its reason); versions as integers where they are counted; no nesting
    beyond MAX_DEPTH, no number beyond 64 bits, no non-finite number. Checked on every read."""
    for k, kind in _CONFIG_KINDS.items():
        v = meta.get(k)
        if v is not None and (not isinstance(v, kind) or (kind is int and isinstance(v, bool))):
            if k in ("algo", "scenario", "seed"):
                return f"algo/scenario must be text and seed an integer, got {k} = {type(v).__name__}"
            return f"{k} must be {'an integer' if kind is int else 'text' if kind is str else 'a mapping'}, got {type(v).__name__}"
    if "seed" in meta and not 0 <= meta["seed"] < 2**64:
        return f"seed must be in [0, 2**64), got {meta['seed']}"
    versions = meta.get("versions") or {}
    for k in ("environment", "algorithm_revision"):
        v = versions.get(k)
        if k in versions and not (isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 10**6):
            return f"versions.{k} must be an integer >= 0, got {v!r}"[:200]  # revision 0: before revisions
    stack = [(meta, 1)]
    while stack:
        obj, depth = stack.pop()
        if depth > MAX_DEPTH:
            return f"is nested deeper than {MAX_DEPTH} levels"
        for v in (obj.values() if isinstance(obj, dict) else obj):
            if isinstance(v, (dict, list)):
                stack.append((v, depth + 1))
            elif isinstance(v, int) and not isinstance(v, bool) and abs(v) >= 2**64:
                return "holds an integer beyond 64 bits"
            elif isinstance(v, float) and not math.isfinite(v):
                return "holds a non-finite number"
    return None


def config_digest(config: dict) -> str:
    """The run's identity, a short sha256 of its config sections (as config.json stores them)."""
    d = {k: config.get(k) for k in CONFIG_SECTIONS}
    d["trainer_config"] = {k: v for k, v in (d["trainer_config"] or {}).items() if k not in NON_SEMANTIC}
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]

__all__ = ["RunDir", "read_metrics", "checkpoint_bytes", "read_checkpoint", "CHECKPOINT_FORMAT", "CHECKPOINT_MAGIC"]

CONFIG, LOG, DONE, CHECKPOINTS, LOCK, TENSORBOARD, SLIM = (
    "config.json", "metrics.jsonl", "DONE", "checkpoints", ".lock", "tensorboard", "policy.pt")
#: What a run directory holds that fleetbench writes (the names a symlink may not take).
ENTRIES = (LOCK, CONFIG, LOG, DONE, CHECKPOINTS, TENSORBOARD)
#: Files that make a directory look like a run (so a missing or bad config.json is reported, not ignored).
RUN_FILES = (CONFIG, LOG, DONE, CHECKPOINTS)

CHECKPOINT_FORMAT = 1
#: A checkpoint file is this line, the SHA-256 of the torch payload that follows, a newline, the payload.
CHECKPOINT_MAGIC = b"fleetbench-checkpoint sha256 "
KEEP_CHECKPOINTS = 2
_NDARRAY = "__ndarray__"


def _warn(msg: str) -> None:
    print(msg, file=sys.stderr)


class RunDir:
    """One run directory (or shipped policy folder) and everything fleetbench does to its files."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.config_path = self.path / CONFIG
        self.log_path = self.path / LOG
        self.done_path = self.path / DONE
        self.ckpt_dir = self.path / CHECKPOINTS

    def __str__(self) -> str:
        return str(self.path)

    @property
    def slim(self) -> bool:
        """A shipped policy: config.json and policy.pt, no checkpoints folder."""
        return (self.path / SLIM).is_file() and not self.ckpt_dir.is_dir()

    # --- ownership ------------------------------------------------------------------------------

    def refuse_links(self) -> None:
        """The one-line error if anything fleetbench writes here is a symbolic link: writing
        through it would change the file it points to (a copied or untrusted run directory)."""
        names = [self.path / n for n in ENTRIES]
        if self.ckpt_dir.is_dir() and not self.ckpt_dir.is_symlink():
            names += sorted(self.ckpt_dir.iterdir())
        for p in names:
            if p.is_symlink():
                raise ConfigError(f"run: {p} is a symbolic link; fleetbench writes only regular files in a run "
                                  "directory (replace the link with a copy of its file)")

    def lock(self, wait: bool = False):
        """An exclusive lock for this process's lifetime (released on exit, also when the owner
        dies: the kernel drops flock locks with the process). Returns the open lock file; a second
        owner gets the one-line error, or waits with ``wait``."""
        import fcntl

        files.make_dirs(self.path)
        self.refuse_links()
        try:  # O_NOFOLLOW: a link planted after the check is not followed either
            f = os.fdopen(files.open_file(self.path / LOCK, os.O_RDWR | os.O_CREAT | os.O_APPEND), "a+")
        except OSError as exc:
            raise ConfigError(f"run: cannot open {self.path / LOCK} ({exc.strerror})") from None
        try:
            fcntl.flock(f, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            f.seek(0)
            owner = f.read().strip() or "another process"
            f.close()
            raise ConfigError(f"run: {self.path} is in use by {owner}; wait for it (--wait) or use another --out") from None
        f.seek(0)
        f.truncate()
        f.write(f"pid {os.getpid()}")
        f.flush()
        return f

    def partial_start(self) -> bool:
        """A start killed before its config.json landed (or an empty directory): only the lock, an
        empty log, a checkpoints folder without a checkpoint and config.json's own temporary file
        (a kill inside its atomic write). Safe to start again from scratch."""
        for p in self.path.iterdir():
            if p.name == LOCK or self._config_temp(p):
                continue
            if p.name == LOG and p.is_file() and p.stat().st_size == 0:
                continue
            if p.name == CHECKPOINTS and p.is_dir() and all(q.name.startswith(".ckpt_") for q in p.iterdir()):
                continue
            return False
        return True

    @staticmethod
    def _config_temp(p: Path) -> bool:
        """The temporary file that ``atomic_write`` writes config.json through."""
        return p.is_file() and p.name.startswith(f".{CONFIG}.") and not p.is_symlink()

    # --- config and DONE ------------------------------------------------------------------------

    def read_config(self) -> dict | None:
        """config.json, or None if there is none; not JSON, not an object, or a config whose content
        does not hash to the ``config_hash`` it records (it was edited after the run started) is
        the one-line error. Every command that reads a run reads it here."""
        if not self.config_path.is_file():
            return None
        try:
            meta = json.loads(self.config_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError, RecursionError, ValueError):
            raise ConfigError(f"run: {self.config_path} is not valid JSON") from None
        if not isinstance(meta, dict):
            raise ConfigError(f"run: {self.config_path} is not a JSON object")
        if "config_hash" in meta:
            try:
                h = config_digest(meta)
            except (TypeError, ValueError, RecursionError):
                h = None
            if h != meta["config_hash"]:
                raise ConfigError(f"run: {self.config_path} does not hash to its config_hash ({h} != "
                                  f"{meta['config_hash']!r}): it was edited after the run started; refusing it")
        problem = config_problem(meta)  # after the hash: an edited fleetbench config is named as edited
        if problem:
            raise ConfigError(f"run: {self.config_path}: {problem}")
        return meta

    def start(self, meta: dict) -> None:
        """A fresh start: the checkpoints folder, config.json (atomically, last of the start's
        files to matter: before it lands the directory is a partial start) and an empty log (a
        killed first run may have left rows)."""
        files.make_dirs(self.ckpt_dir)
        for p in self.path.iterdir():  # a killed start's half-written config.json
            if self._config_temp(p):
                files.unlink(p)
        atomic_write_text(self.config_path, json.dumps(meta, indent=2, default=str) + "\n")
        os.close(files.open_file(self.log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC))

    def done(self) -> dict | None:
        """DONE's contents ({} if it is unreadable), or None if the run is not marked done."""
        if not self.done_path.is_file():
            return None
        try:
            d = json.loads(self.done_path.read_text())
        except (ValueError, RecursionError):  # not JSON, not UTF-8, a 5,000-digit number, deep nesting
            return {}
        if not isinstance(d, dict):
            return {}
        # only fields of the kinds fleetbench writes: callers compare them with budgets
        return {k: v for k, v in d.items() if (k in ("env_steps", "updates") and type(v) is int and v >= 0)
                or (k == "stopped_early" and type(v) is bool)}

    def mark_done(self, counters: dict) -> None:
        atomic_write_text(self.done_path, json.dumps({"env_steps": counters["env_steps"], "updates": counters["update"],
                                                      "stopped_early": counters["stopped_early"]}) + "\n")

    def clear_done(self) -> None:
        files.unlink(self.done_path)

    def write_slim(self, meta: dict, payload: dict) -> Path:
        """A shipped policy: policy.pt (the actor's checkpoint), then config.json."""
        files.make_dirs(self.path)
        atomic_write_bytes(self.path / SLIM, checkpoint_bytes(payload))
        atomic_write_text(self.config_path, json.dumps(meta, indent=2, default=str) + "\n")
        return self.path

    # --- the log --------------------------------------------------------------------------------

    def open_log(self):
        """The log, opened for appending (rows are flushed as written; fsync at checkpoints)."""
        return os.fdopen(files.open_file(self.log_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT), "a")

    def log_size(self) -> int:
        return os.path.getsize(self.log_path)

    def cut_log(self, offset: int, echo=_warn) -> None:
        """Cut the log back to a checkpoint's byte length. Never extend it: a log that lost bytes
        the checkpoint had keeps its whole lines (a torn last line is dropped), with a warning."""
        path = self.log_path
        if not path.exists():
            echo(f"warning: {path} is missing; its rows up to the checkpoint are lost, continuing with a new log")
            os.close(files.open_file(path, os.O_WRONLY | os.O_CREAT))
            return
        size = path.stat().st_size
        with os.fdopen(files.open_file(path, os.O_RDWR), "r+b") as f:
            if size >= offset:
                f.truncate(offset)
                return
            data = f.read()
            keep = data.rfind(b"\n") + 1
            f.truncate(keep)
        echo(f"warning: {path} holds {size} of the checkpoint's {offset} bytes; kept its {keep} bytes of whole "
             f"lines, the rows in between are lost")

    def read_log(self) -> list[dict]:
        return read_metrics(self.log_path)

    def write_csv(self) -> list[Path]:
        """metrics.jsonl as spreadsheets: ``updates.csv`` and ``evals.csv``, one column per key (the
        union over the rows, in first-seen order; a value a row lacks is empty), rewritten whole
        from the log, so that they never hold a row the log does not (after a resume cut it)."""
        import csv
        import io

        rows = self.read_log()
        out = []
        for kind, name in (("update", "updates.csv"), ("eval", "evals.csv")):
            sel = [r for r in rows if r.get("kind") == kind]
            cols = list(dict.fromkeys(k for r in sel for k in r if k != "kind"))
            buf = io.StringIO()
            w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
            w.writeheader()
            w.writerows([{k: ("" if r.get(k) is None else r[k]) for k in cols} for r in sel])
            atomic_write_text(self.path / name, buf.getvalue())
            out.append(self.path / name)
        return out

    def log_mtime(self) -> float:
        """When the log was last written (0 if there is none): a run resumed in this sitting has
        written since it began; a partial run still waiting its turn has not."""
        try:
            return os.path.getmtime(self.log_path)
        except OSError:
            return 0.0

    def last_steps(self) -> int:
        """The env steps the log has reached (0 if none yet), read from its end: cheap enough for
        a progress display that polls every run."""
        try:
            with open(self.log_path, "rb") as f:
                f.seek(max(0, os.path.getsize(self.log_path) - 4096))
                tail = f.read().decode(errors="replace").splitlines()
        except OSError:
            return 0
        for line in reversed(tail):
            try:
                return int(json.loads(line).get("env_steps", 0))
            except (ValueError, TypeError, AttributeError, RecursionError):
                continue
        return 0

    # --- checkpoints ----------------------------------------------------------------------------

    def checkpoints(self) -> list[Path]:
        """Finished checkpoints, newest first (a shipped policy's policy.pt)."""
        if self.slim:
            return [self.path / SLIM]
        return sorted(self.ckpt_dir.glob("ckpt_*.pt"), reverse=True)

    def drop_partial_checkpoints(self) -> None:
        """Writes that were killed half-way: never renamed, never read."""
        for stale in self.ckpt_dir.glob(".ckpt_*"):
            files.unlink(stale)

    def write_checkpoint(self, update: int, payload: dict) -> Path:
        """Atomic (temporary file, fsync, rename) and checksummed; the newest two are kept, so one
        bad checkpoint never loses the run."""
        path = self.ckpt_dir / f"ckpt_{update:07d}.pt"
        data = checkpoint_bytes(payload)

        def w(tmp: str) -> None:
            with open(tmp, "wb") as f:
                f.write(data)
            if os.environ.get("FLEETBENCH_CRASH_DURING_CHECKPOINT") == str(update):  # test hook: die mid-write
                with open(tmp, "r+b") as f:
                    f.truncate(os.path.getsize(tmp) // 2)
                os._exit(17)

        atomic_write(path, w)
        for old in self.checkpoints()[KEEP_CHECKPOINTS:]:
            files.unlink(old)
        return path

    def load_checkpoint(self, scenario: str, num_agents: int, accept: Callable[[dict, Path], None] | None = None,
                        echo=_warn) -> tuple[dict, Path]:
        """The newest checkpoint that is a fleetbench checkpoint of ``scenario`` at ``num_agents``
        and that ``accept(ck, path)`` takes (it raises ConfigError otherwise; the caller loads the
        weights there). A failing newer one falls back to the next with a warning."""
        ckpts = self.checkpoints()
        if not ckpts:
            raise ConfigError(f"run: {self.path} has no finished checkpoint yet")
        for k, path in enumerate(ckpts):
            try:
                ck = _checked(path, scenario, num_agents)
                if accept is not None:
                    accept(ck, path)
                return ck, path
            except ConfigError as exc:
                if k == len(ckpts) - 1:
                    if k == 0:
                        raise
                    raise ConfigError(f"run: {self.path} has no valid checkpoint left ({exc})") from None
                echo(f"warning: {exc}; falling back to {ckpts[k + 1].name}")
        raise AssertionError("unreachable")


def _checked(path: Path, scenario: str, num_agents: int) -> dict:
    try:
        ck = read_checkpoint(path)
        if not isinstance(ck, dict) or type(ck.get("format")) is not int or ck["format"] != CHECKPOINT_FORMAT:
            raise ValueError("not a fleetbench checkpoint")
        if type(ck.get("num_agents")) is not int or not isinstance(ck.get("scenario"), str):
            raise ValueError("its scenario and number of robots are not recorded")
    except Exception as exc:  # noqa: BLE001
        why = str(exc) or type(exc).__name__
        raise ConfigError(f"checkpoint: {path} is corrupted or not a fleetbench checkpoint ({why})") from None
    if ck.get("num_agents") != num_agents or ck.get("scenario") != scenario:
        raise ConfigError(f"checkpoint: {path} is from {ck.get('scenario')} (N = {ck.get('num_agents')}), "
                          f"not {scenario} (N = {num_agents})")
    return ck


#: A training checkpoint's counters: each an integer >= 0 (``wall`` seconds, ``stopped_early`` a bool).
COUNTERS = ("update", "env_steps", "cum_depletions", "cum_episodes", "above")


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def counters_problem(ck: dict, keys: tuple[str, ...] = COUNTERS) -> str | None:
    """What is wrong with a checkpoint's counters (None: nothing); eval and export read two of them."""
    c = ck.get("counters")
    if not isinstance(c, dict):
        return "has no counters"
    for k in keys:
        if not (type(c.get(k)) is int and 0 <= c[k] < 2**53):
            return f"counters.{k} must be an integer >= 0, got {c.get(k)!r}"[:200]
    return None


def training_payload_problem(ck: dict, num_envs: int) -> str | None:
    """What is wrong with a checksummed training checkpoint's payload (None: nothing), checked
    before any of it is restored, so that resuming from it cannot fail half-way (a checksum proves
    the file is whole, not that whoever wrote it was fleetbench)."""
    import numpy as np

    problem = counters_problem(ck)
    if problem:
        return problem
    c = ck["counters"]
    if not (_number(c.get("wall")) and c["wall"] >= 0) or not isinstance(c.get("stopped_early"), bool):
        return "counters.wall must be seconds >= 0 and counters.stopped_early true or false"
    for k in ("algo", "env"):
        if not isinstance(ck.get(k), dict):
            return f"has no {k} state (a mapping)"
    ep = ck.get("ep_return")
    if not (isinstance(ep, np.ndarray) and ep.shape == (num_envs,) and ep.dtype.kind == "f" and np.isfinite(ep).all()):
        return f"ep_return must be {num_envs} finite numbers (one per environment)"
    ev = ck.get("last_eval")
    if ev is not None and not (isinstance(ev, dict) and all(isinstance(k, str) and (_number(v) or v is None)
                                                               for k, v in ev.items())):
        return "last_eval must be empty or a mapping of metric names to numbers"
    off = ck.get("log_offset")
    if not (isinstance(off, int) and not isinstance(off, bool) and 0 <= off < 2**53):
        return f"log_offset must be a byte count >= 0, got {off!r}"[:200]
    return None


# --- the checkpoint format ----------------------------------------------------------------------

def _to_plain(obj):
    """numpy arrays -> tagged tensors, numpy scalars -> Python numbers: what ``torch.load(...,
    weights_only=True)`` accepts, so loading a checkpoint never runs pickled code."""
    import numpy as np
    import torch

    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            raise TypeError("a checkpoint cannot hold object arrays")
        return {_NDARRAY: torch.from_numpy(np.ascontiguousarray(obj).copy())}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {k: _to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_to_plain(v) for v in obj)
    return obj


def _from_plain(obj):
    if isinstance(obj, dict):
        if len(obj) == 1 and _NDARRAY in obj:
            return obj[_NDARRAY].numpy()
        return {k: _from_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_from_plain(v) for v in obj)
    return obj


def checkpoint_bytes(payload: dict) -> bytes:
    """A checkpoint file's bytes: the magic line with the SHA-256 of the torch payload, then the
    payload (tensors and plain types only)."""
    import torch

    buf = io.BytesIO()
    torch.save(_to_plain(payload), buf)
    blob = buf.getvalue()
    return CHECKPOINT_MAGIC + hashlib.sha256(blob).hexdigest().encode() + b"\n" + blob


def read_checkpoint(path: Path) -> dict:
    """The payload of a checkpoint file, its checksum verified, loaded with ``weights_only=True``
    (tensors and plain types: a checkpoint from someone else's run directory cannot run code).
    A file from before checksums loads only if it holds nothing but tensors and plain types."""
    import warnings

    import torch

    raw = Path(path).read_bytes()
    if not raw:
        raise ValueError("it is empty")
    if raw.startswith(CHECKPOINT_MAGIC):
        head, _, blob = raw.partition(b"\n")
        if hashlib.sha256(blob).hexdigest().encode() != head[len(CHECKPOINT_MAGIC):]:
            raise ValueError("its contents do not match its checksum")
        raw = blob
    try:
        with warnings.catch_warnings():  # torch warns about the refused globals before it refuses them
            warnings.simplefilter("ignore")
            return _from_plain(torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True))
    except pickle.UnpicklingError:
        raise ValueError("it holds pickled objects other than tensors and plain types, which weights-only "
                         "loading refuses (a file from an older fleetbench: `python -m fleetbench.bench.policy_io upgrade RUN` "
                         "converts a run you trust)") from None


def upgrade_checkpoints(run: str | os.PathLike) -> list[str]:
    """Rewrite a run's checkpoints from before weights-only loading (pickled numpy) in the current
    format. This unpickles them with ``weights_only=False``, which can run code: only for run
    directories you made or trust."""
    import torch

    done = []
    for path in RunDir(run).checkpoints():
        raw = path.read_bytes()
        blob = raw.partition(b"\n")[2] if raw.startswith(b"fleetbench-checkpoint") else raw
        payload = torch.load(io.BytesIO(blob), map_location="cpu", weights_only=False)
        atomic_write_bytes(path, checkpoint_bytes(payload))
        done.append(str(path))
    return done


# --- the log format -----------------------------------------------------------------------------

def _row_problem(row: dict) -> str | None:
    """Why a metrics row cannot be read (None: it can): every value a number, text, true/false or
    null (no nesting); update and eval rows with their step count."""
    kind = row.get("kind")
    if kind not in ("update", "eval"):
        return None  # other tools' rows ride along; nothing of fleetbench reads them
    for k, v in row.items():
        if k == "kind" or (v is None and (kind == "update" or k == "lambda")):
            continue  # an update without finished episodes has no train_* values; an arm without lambda none
        if not (isinstance(v, float) or (isinstance(v, int) and not isinstance(v, bool) and abs(v) < 2**64)):
            return f"is an {kind} row whose {k!r} is not a number"  # NaN is a number here: "no value"
    v = row.get("env_steps")
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
        return f"is an {kind} row without an env_steps number >= 0"
    return None


def read_metrics(path: str | os.PathLike) -> list[dict]:
    """metrics.jsonl rows. A last line cut off by a killed writer (no newline after it, no NUL
    byte in it) is ignored; any other bad line raises, a last one that ends in a newline included
    (the writer finished it: it is damage, not a torn write), and so do NUL bytes (a file system
    that lost data), rows that are not JSON objects and update or eval rows without ``env_steps``."""
    path = Path(path)
    rows, first = [], {}
    text = path.read_text(errors="replace") if path.exists() else ""
    lines = text.split("\n")
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        where = f"runs: {path} line {i + 1}"
        if "\x00" in line:
            raise ConfigError(f"{where} holds NUL bytes (a damaged file)")
        try:
            row = json.loads(line)
        except (ValueError, RecursionError) as exc:  # a JSONDecodeError, a 5,000-digit number, deep nesting
            if i == len(lines) - 1 and isinstance(exc, json.JSONDecodeError):  # the torn tail of an interrupted run
                break
            raise ConfigError(f"{where} is not valid JSON") from None
        if not isinstance(row, dict):
            raise ConfigError(f"{where} is not a JSON object")
        problem = _row_problem(row)
        if problem:
            raise ConfigError(f"{where} {problem}")
        kind = row.get("kind") if isinstance(row.get("kind"), str) else None
        if kind in first:  # analysis reads every row of a kind alike: none may lack what the first holds
            lacks = sorted(first[kind] - row.keys())
            if lacks:
                raise ConfigError(f"{where} is an {kind} row without {lacks[0]!r}, which the log's first {kind} row holds")
        elif kind in ("update", "eval"):
            first[kind] = set(row)
        rows.append(row)
    return rows
