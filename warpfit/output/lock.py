"""The output folder locked for one run: OUT/warpfit-run.lock, made with O_EXCL and holding the run's pid, host,
process start time and a token. A second run into the same folder is refused in one line naming the other pid; a
lock whose process is gone (killed, SIGKILL) is taken over with a warning. Pieces of a run that work into the
folder from other processes (Dask workers, :mod:`warpfit.pipeline.distributed`) run under :func:`inherited` with
the top-level run's lock: they neither take nor release it, in that folder or below it.
"""

from __future__ import annotations

import contextlib
import contextvars
import json
import os
import secrets
import socket
import time
import warnings
import weakref
from pathlib import Path

from ..errors import OutputError

LOCK_FILE = "warpfit-run.lock"
YOUNG_S = 10.0  # an empty or unreadable lock younger than this is a run starting now (created, not yet written)
_INHERITED: contextvars.ContextVar[tuple] = contextvars.ContextVar("warpfit_inherited_locks", default=())


def _start_ticks(pid: int):
    """A process's start time in clock ticks since boot (Linux /proc), telling a reused pid from the original."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return int(stat[stat.rindex(")") + 2:].split()[19])
    except (OSError, ValueError, IndexError):
        return None


def _alive(info: dict) -> bool:
    """Whether the process that wrote ``info`` may still run (a lock of another host always may)."""
    if info.get("host") != socket.gethostname():
        return True
    pid = info.get("pid")
    if isinstance(pid, bool) or not isinstance(pid, int) or pid <= 0:
        return False
    if os.name == "nt":  # os.kill(pid, 0) would end the process there: the lock is taken as held
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        pass
    ticks = info.get("start")
    now = _start_ticks(pid)
    return ticks is None or now is None or ticks == now


def _read(path: Path):
    """(the lock's bytes, its record or None when unreadable), or None when there is no lock."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError:
        return b"", None
    try:
        info = json.loads(data)
    except (ValueError, RecursionError):
        return data, None
    return data, info if isinstance(info, dict) else None


class RunLock:
    """OUT/warpfit-run.lock of one run: :meth:`acquire` before anything is written, :meth:`release` at its end."""

    def __init__(self):
        self.path: Path | None = None
        self.token: str | None = None
        self.owned = False
        self._finalizer = None

    def spec(self):
        """(folder, token) for :func:`inherited` in the run's pieces; None when not held."""
        return None if self.path is None else (str(self.path.parent), self.token)

    def acquire(self, out) -> None:
        out = Path(out)
        for folder, token in _INHERITED.get():
            if out == Path(folder) or Path(folder) in out.parents:
                held = _read(Path(folder) / LOCK_FILE)
                if held is None or held[1] is None or held[1].get("token") != token:
                    raise OutputError(f"--out {folder}: the run this piece belongs to no longer holds the folder "
                                      f"(its {LOCK_FILE} is gone or another run's): run the fit again")
                self.path, self.token = Path(folder) / LOCK_FILE, token
                return
        path = out / LOCK_FILE
        token = secrets.token_hex(8)
        record = json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "start": _start_ticks(os.getpid()),
                             "token": token, "since": time.strftime("%Y-%m-%d %H:%M:%S")}).encode()
        for _ in range(5):
            try:
                fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                self._refuse_or_clear(out, path)
                continue
            try:
                os.write(fd, record)
            finally:
                os.close(fd)
            self.path, self.token, self.owned = path, token, True
            # released when the run ends, else when this object is dropped (an abandoned run) or at exit
            self._finalizer = weakref.finalize(self, _remove, path, token)
            return
        raise OutputError(f"--out {out}: cannot lock the folder ({path} keeps coming back): is another run "
                          f"starting there? Choose another --out")

    def _refuse_or_clear(self, out: Path, path: Path) -> None:
        held = _read(path)
        if held is None:  # removed meanwhile: try again
            return
        data, info = held
        if info is None:
            try:
                young = time.time() - path.stat().st_mtime < YOUNG_S
            except OSError:
                return
            if young:
                raise OutputError(f"--out {out} is in use by another warpfit run starting now ({path}): wait for "
                                  f"it to end or choose another --out")
            what = "an unreadable lock"
        elif _alive(info):
            where = "" if info.get("host") == socket.gethostname() else f" on host {info.get('host')}"
            raise OutputError(f"--out {out} is in use by another warpfit run (pid {info.get('pid')}{where}, since "
                              f"{info.get('since', '?')}): wait for it to end or choose another --out (delete "
                              f"{path} if that run is over)")
        else:
            what = f"the lock of an ended run (pid {info.get('pid')}, since {info.get('since', '?')})"
        # set the stale lock aside under a name of our own, and put it back if it was replaced meanwhile
        aside = path.with_name(f"{LOCK_FILE}.{secrets.token_hex(4)}.stale")
        try:
            os.rename(path, aside)
        except FileNotFoundError:
            return
        try:
            if aside.read_bytes() != data:  # another run took it over first: its live lock goes back
                with contextlib.suppress(FileExistsError):
                    os.link(aside, path)
                return
        finally:
            aside.unlink(missing_ok=True)
        warnings.warn(f"--out {out}: took over {what}", stacklevel=4)

    def release(self) -> None:
        """Remove the lock when this run holds it (an inherited one stays with its owner)."""
        self.owned = False
        if self._finalizer is not None:
            self._finalizer()


def _remove(path: Path, token: str) -> None:
    """Remove the lock at ``path`` if it is still the one with ``token``."""
    held = _read(path)
    if held is not None and held[1] is not None and held[1].get("token") == token:
        with contextlib.suppress(OSError):
            path.unlink()


@contextlib.contextmanager
def inherited(spec):
    """Run a piece of a run under that run's lock (``spec``: :meth:`RunLock.spec`; None: nothing inherited)."""
    if spec is None:
        yield
        return
    reset = _INHERITED.set(_INHERITED.get() + (tuple(spec),))
    try:
        yield
    finally:
        _INHERITED.reset(reset)
