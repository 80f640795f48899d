"""What every command's parser shares: the parser class (defaults in every help line, the
one-line usage error with exit code 2), argument types that name their rule, and the options
several commands take (``--seed``, ``--device``, ``--set``)."""

from __future__ import annotations

import argparse
import os

__all__ = ["Parser", "POSITIVE", "NONNEG", "out_dir", "out_file", "device_type", "seed_option", "device_option",
           "parse_overrides", "config_option", "read_config_file", "settings"]


class _Help(argparse.HelpFormatter):
    """Every help line shows its default (where there is one to show)."""

    def _get_help_string(self, action):
        h = action.help or ""
        d = action.default
        if "%(default)" in h or action.required or d is None or d is False or d == [] or d is argparse.SUPPRESS:
            return h
        return h + " (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """Defaults shown in every help line; a usage error is the one-line error, exit 2."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _Help)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        self.exit(2, f"fleetbench: error: {message}\n")


def _int(rule: str, lo: int):
    """An argparse type: an integer >= lo (the message names the rule; argparse names the flag)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer {rule}, got {text!r}") from None
        if value < lo:
            raise argparse.ArgumentTypeError(f"must be {rule}, got {value}")
        return value

    parse.__name__ = f"int {rule}"
    return parse


POSITIVE, NONNEG = _int(">= 1", 1), _int(">= 0", 0)


def out_dir(text: str) -> str:
    """An output folder: new, or an existing directory (never a file)."""
    if os.path.exists(text) and not os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"{text} exists and is not a directory")
    return text


def out_file(text: str) -> str:
    if os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"{text} is a directory, not a file")
    return text


def device_type(text: str) -> str:
    if text == "cpu":
        return text
    if text == "cuda" or text.startswith("cuda:"):
        import torch

        if not torch.cuda.is_available():
            raise argparse.ArgumentTypeError(f"{text} requested but torch sees no CUDA device")
        return text
    raise argparse.ArgumentTypeError(f"must be 'cpu', 'cuda' or 'cuda:N', got {text!r}")


def seed_option(q, default: int = 0, what: str = "random seed") -> None:
    q.add_argument("--seed", type=NONNEG, default=default, help=what)


def device_option(q) -> None:
    q.add_argument("--device", type=device_type, default="cpu", help="torch device: cpu, cuda or cuda:N")


def config_option(q) -> None:
    q.add_argument("--config", default=None, metavar="FILE.toml",
                   help="settings from a TOML file: algorithm fields at the top, [env] and [train] tables for "
                        "env.FIELD and train.FIELD (the keys of --set; --set overrides the file)")


def read_config_file(path: str) -> dict:
    """A TOML settings file as ``--set``'s KEY -> value (typed: TOML's numbers, strings, booleans, arrays)."""
    import tomllib

    from fleetbench.common import ConfigError

    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except OSError as exc:
        raise ConfigError(f"--config: cannot read {path} ({exc.strerror})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"--config: {path} is not valid TOML ({' '.join(str(exc).split())})") from None
    out = {}
    for k, v in data.items():
        if isinstance(v, dict):
            if k not in ("env", "train"):
                raise ConfigError(f"--config: {path}: table [{k}] is not one of [env] and [train]")
            for kk, vv in v.items():
                if isinstance(vv, dict):
                    raise ConfigError(f"--config: {path}: [{k}.{kk}] nests too deep; write {k}.{kk} = VALUE")
                out[f"{k}.{kk}"] = vv
        else:
            out[k] = v
    return out


def settings(args, as_text: bool = False) -> dict:
    """The run settings a command was given: ``--config FILE`` first, ``--set`` over it
    (``as_text``: every value as ``--set`` would spell it, for plans stored as text)."""
    base = read_config_file(args.config) if getattr(args, "config", None) else {}
    if as_text:
        base = {k: str(v).lower() if isinstance(v, bool) else ",".join(map(str, v)) if isinstance(v, list) else str(v)
                for k, v in base.items()}
    return {**base, **parse_overrides(args.set)}


def parse_overrides(pairs: list[str]) -> dict:
    """``--set KEY=VALUE`` pairs as a dict (a pair without ``=`` is the one-line error)."""
    from fleetbench.common import ConfigError

    out = {}
    for p in pairs or []:
        if "=" not in p:
            raise ConfigError(f"--set: expected KEY=VALUE, got {p!r}")
        k, v = (x.strip() for x in p.split("=", 1))
        if k in out:
            raise ConfigError(f"--set: {k} is given twice ({out[k]!r} and {v!r}); give it once")
        out[k] = v
    return out
