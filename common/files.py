"""Writing files inside a folder someone else may have made: no write ever leaves it.

A received runs folder is data. A symbolic link planted in it (``recv/figures -> ~/notes``,
``recv/<run> -> /elsewhere``) must not carry fleetbench's writes out of it. The rule: every path
fleetbench writes, creates, truncates, removes or locks is reached from a *root* (the folder the
user named, or the default a command computed) one component at a time with ``openat`` and
``O_NOFOLLOW``, never by handing the kernel the whole path; a link anywhere below the root is the
one-line error, raised before anything is written. The root itself may be a link: the user named it.

Why openat and not a check of the path followed by ``open(path)``: the walk holds each directory
open, so a link swapped in after the check is not followed either (no time-of-check race for our
own writes). Writers that take a path and open it themselves (Optuna's journal, TensorBoard) get
:func:`check` just before: a planted link is refused; a concurrent writer in the folder could
write its files directly anyway.

Roots are declared with :func:`root` (a context manager) by each entry point that writes: the
outermost declared root that holds a path is the one its walk starts from, so a sweep's folder
also guards the runs it trains inside it. A path under no declared root is walked from its
nearest existing ancestor: the folders fleetbench creates are checked, nothing else (the
behaviour of a plain ``mkdir -p``).
"""

from __future__ import annotations

import contextlib
import contextvars
import errno
import os
import re
import secrets
import stat
from pathlib import Path
from typing import Callable, Iterator

from . import ConfigError

__all__ = ["root", "check", "make_dirs", "open_file", "unlink", "remove_stale_temps", "atomic_write", "atomic_write_bytes",
           "atomic_write_text", "default_mode", "LinkError"]

_ROOTS: contextvars.ContextVar[tuple[str, ...]] = contextvars.ContextVar("fleetbench_write_roots", default=())
_DIR_FLAGS = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0)
#: Where a descriptor's directory can be named as a path (Linux): writers that want a path write
#: through the directory the walk opened, not through a name the kernel would resolve again.
_FD_PATHS = os.path.isdir("/proc/self/fd")


class LinkError(ConfigError):
    """A symbolic link on the way from a root to a write (the CLI prints it as the one-line error)."""


def _abs(path: str | os.PathLike) -> str:
    return os.path.abspath(os.fspath(path))  # lexical: ``..`` is collapsed, nothing is resolved


@contextlib.contextmanager
def root(*paths: str | os.PathLike | None) -> Iterator[None]:
    """Declare folders the user named: writes under them are walked from them, links refused."""
    add = tuple(_abs(p) for p in paths if p is not None and str(p) != "")
    token = _ROOTS.set(_ROOTS.get() + add)
    try:
        yield
    finally:
        _ROOTS.reset(token)


def _declared(path: str) -> str | None:
    """The outermost declared root holding ``path`` (None if none does)."""
    held = [r for r in _ROOTS.get() if path == r or path.startswith(r.rstrip(os.sep) + os.sep)]
    return min(held, key=len) if held else None


def _root_of(path: str) -> str:
    """Where the walk to folder ``path`` starts: its declared root, else its nearest existing
    ancestor (``path`` itself if it exists)."""
    top = _declared(path)
    if top is not None:
        return top
    p = path
    while not os.path.isdir(p) and os.path.dirname(p) != p:
        p = os.path.dirname(p)
    return p


def _below_root(path: str) -> bool:
    """A file that a declared root holds and that is not the root itself (the user's own name)."""
    top = _declared(path)
    return top is not None and top != path


def _walk(path: str, create: bool) -> int:
    """An open descriptor of directory ``path``, reached from its root without following links
    below the root; missing folders are made when ``create``. Raises the one-line error."""
    top = _root_of(path)
    if create:
        if os.path.islink(top) and not os.path.exists(top):
            raise ConfigError(f"files: {top} is a symbolic link to {os.readlink(top)}, which does not exist")
        os.makedirs(top, exist_ok=True)
    try:
        fd = os.open(top, os.O_RDONLY | os.O_DIRECTORY | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        if not create:
            raise  # nothing below a folder that does not exist can be a link (check, unlink)
        raise ConfigError(f"files: cannot open folder {top} (it vanished)") from None
    except OSError as exc:
        raise ConfigError(f"files: cannot open folder {top} ({exc.strerror})") from None
    rest = os.path.relpath(path, top)
    parts = [] if rest == "." else rest.split(os.sep)
    here = top
    try:
        for part in parts:
            here = os.path.join(here, part)
            try:
                nxt = os.open(part, _DIR_FLAGS, dir_fd=fd)
            except OSError as exc:
                nxt = _step_failed(exc, part, fd, here, top, create)
            os.close(fd)
            fd = nxt
    except BaseException:
        os.close(fd)
        raise
    return fd


def _step_failed(exc: OSError, part: str, fd: int, here: str, top: str, create: bool) -> int:
    try:
        st = os.stat(part, dir_fd=fd, follow_symlinks=False)
    except FileNotFoundError:
        st = None
    if st is not None and stat.S_ISLNK(st.st_mode):
        raise _link_error(here, top) from None
    if st is not None and not stat.S_ISDIR(st.st_mode):
        raise ConfigError(f"files: {here} is not a folder; fleetbench needs a folder there") from None
    if st is None and create:
        try:
            os.mkdir(part, default_mode(directory=True), dir_fd=fd)
        except FileExistsError:
            pass
        return os.open(part, _DIR_FLAGS, dir_fd=fd)
    if st is None:
        raise FileNotFoundError(errno.ENOENT, os.strerror(errno.ENOENT), here)
    raise exc


def _link_error(here: str, top: str) -> Exception:
    return LinkError(f"files: {here} is a symbolic link inside {top}; fleetbench follows no link below the "
                     "folder you named when it writes (replace the link with a real folder or file)")


def check(path: str | os.PathLike, create: bool = False) -> Path:
    """Refuse a link on the way to ``path`` (the file itself included) for a writer that opens the
    path itself; makes its folder when ``create``. Returns ``path``."""
    p = _abs(path)
    try:
        fd = _walk(os.path.dirname(p), create=create)
    except FileNotFoundError:  # a folder on the way does not exist yet: nothing below it is a link
        return Path(path)
    try:
        st = os.stat(os.path.basename(p), dir_fd=fd, follow_symlinks=False)
    except FileNotFoundError:
        st = None
    finally:
        os.close(fd)
    if st is not None and stat.S_ISLNK(st.st_mode) and _below_root(p):
        raise _link_error(p, _declared(p))
    return Path(path)


def make_dirs(path: str | os.PathLike) -> Path:
    """``mkdir -p`` that follows no link below the root."""
    os.close(_walk(_abs(path), create=True))
    return Path(path)


def open_file(path: str | os.PathLike, flags: int, mode: int = 0o666, create_dirs: bool = True) -> int:
    """``os.open`` of ``path`` reached from its root, ``O_NOFOLLOW`` on the file itself."""
    p = _abs(path)
    fd = _walk(os.path.dirname(p), create=create_dirs)
    name = os.path.basename(p)
    try:
        return os.open(name, flags | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0), mode, dir_fd=fd)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise _link_error(p, _declared(p) or os.path.dirname(p)) from None
        exc.filename = p
        raise
    finally:
        os.close(fd)


def unlink(path: str | os.PathLike, missing_ok: bool = True) -> None:
    """Remove a file (or a link: the entry, never its target) reached from its root."""
    p = _abs(path)
    try:
        fd = _walk(os.path.dirname(p), create=False)
    except FileNotFoundError:
        if missing_ok:
            return
        raise
    try:
        os.unlink(os.path.basename(p), dir_fd=fd)
    except FileNotFoundError:
        if not missing_ok:
            raise
    finally:
        os.close(fd)


#: The temporary files :func:`atomic_write` makes (``.NAME.<8 hex>[SUFFIX]``).
TEMP = re.compile(r"\.(?P<name>.+)\.[0-9a-f]{8}(\.[A-Za-z0-9]+)?")


def remove_stale_temps(folder: str | os.PathLike, older_than_s: float = 60.0) -> list[str]:
    """Remove the temporary files a killed writer left in ``folder`` (none younger than
    ``older_than_s``: a live writer's file is seconds old). Returns the names removed."""
    import time

    gone = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return gone
    for e in entries:
        if TEMP.fullmatch(e.name) and e.is_file(follow_symlinks=False):
            if time.time() - e.stat(follow_symlinks=False).st_mtime > older_than_s:
                unlink(e.path)
                gone.append(e.name)
    return gone


def default_mode(directory: bool = False) -> int:
    """The mode ``open``/``mkdir`` would give a new file or folder under the process's umask
    (``mkstemp``/``mkdtemp`` make them private, 0600/0700, which hides reports on shared machines)."""
    mask = os.umask(0)
    os.umask(mask)
    return (0o777 if directory else 0o666) & ~mask


def atomic_write(path: str | os.PathLike, write: Callable[[str], None]) -> Path:
    """Call ``write(tmp_path)``, fsync, then rename onto ``path``: readers never see a partial file.
    The temporary file is made in the folder the walk opened and renamed there; a link at ``path``
    below the root is refused (at the root, the user's own named file, it is replaced, not followed).
    The file keeps the mode of the one it replaces, or gets the umask's default."""
    p = _abs(path)
    name = os.path.basename(p)
    dfd = _walk(os.path.dirname(p), create=True)
    try:
        try:
            old = os.stat(name, dir_fd=dfd, follow_symlinks=False)
        except FileNotFoundError:
            old = None
        if old is not None and stat.S_ISLNK(old.st_mode) and _below_root(p):
            raise _link_error(p, _declared(p))
        if old is not None and stat.S_ISDIR(old.st_mode):
            raise ConfigError(f"files: {p} is a folder where fleetbench writes a file; give another name or move it")
        suffix = Path(name).suffix
        for _ in range(100):
            tmp = f".{name}.{secrets.token_hex(4)}{suffix}"
            try:
                os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600, dir_fd=dfd))
                break
            except FileExistsError:
                continue
        tmp_path = f"/proc/self/fd/{dfd}/{tmp}" if _FD_PATHS else os.path.join(os.path.dirname(p), tmp)
        try:
            write(tmp_path)
            f = os.open(tmp, os.O_RDONLY | os.O_NOFOLLOW, dir_fd=dfd)
            try:
                os.fsync(f)
                mode = old.st_mode & 0o7777 if old is not None and stat.S_ISREG(old.st_mode) else default_mode()
                os.fchmod(f, mode)
            finally:
                os.close(f)
            os.replace(tmp, name, src_dir_fd=dfd, dst_dir_fd=dfd)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp, dir_fd=dfd)
            raise
    finally:
        os.close(dfd)
    return Path(path)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    def w(tmp: str) -> None:
        with open(tmp, "wb") as f:
            f.write(data)

    return atomic_write(path, w)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    def w(tmp: str) -> None:
        with open(tmp, "w") as f:
            f.write(text)

    return atomic_write(path, w)
