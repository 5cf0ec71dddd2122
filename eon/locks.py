"""Lock files that one process at a time holds: a training's run directory, a prepared
dataset folder, a study run. ``fcntl.flock`` on the file, the pid written inside for messages."""

from __future__ import annotations

import fcntl
import os
from pathlib import Path


_HELD_LOCKS: dict[str, int] = {}  # lock path -> open descriptor holding its flock


def take_pid_lock(lock: Path) -> bool:
    """Take the lock file ``lock`` for this process (``fcntl.flock`` on it, the pid written inside
    for messages); False when another live process holds it. The kernel drops the flock of a
    process that dies, so a lock left by a killed process is taken over; one this process holds
    is taken again. A file holding the pid of another live process that does not flock it (an
    older eon) counts as held too. Release with `release_pid_lock`."""
    lock = Path(lock)
    if str(lock) in _HELD_LOCKS:
        return True
    for _ in range(20):
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return False
        try:  # the path may have been released (unlinked) and made anew since we opened it
            same = os.fstat(fd).st_ino == os.stat(lock).st_ino
        except FileNotFoundError:
            same = False
        if not same:
            os.close(fd)
            continue
        try:
            holder = int(os.pread(fd, 32, 0).decode().strip() or 0)
        except ValueError:
            holder = 0
        if holder and holder != os.getpid() and _process_alive(holder):
            os.close(fd)
            return False
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        _HELD_LOCKS[str(lock)] = fd
        return True
    return False


def release_pid_lock(lock: Path) -> None:
    """Give back a lock taken by `take_pid_lock` (the file is removed); nothing if not held."""
    fd = _HELD_LOCKS.pop(str(Path(lock)), None)
    if fd is None:
        return
    Path(lock).unlink(missing_ok=True)  # while still flocked: a waiter then sees another inode
    os.close(fd)


def live_holder(lock: Path) -> int | None:
    """The pid written in ``lock`` when that process is alive (it holds the lock), else None."""
    try:
        pid = int(Path(lock).read_text().strip() or 0)
    except (OSError, ValueError):
        return None
    return pid if pid and _process_alive(pid) else None


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def take_pid_lock_or_refuse(lock: Path, busy: str) -> Path:
    """`take_pid_lock`, or ValueError(``busy`` with ``{pid}`` replaced by the holder's pid) when
    another process holds it; returns ``lock``."""
    if not take_pid_lock(lock):
        holder = Path(lock).read_text().strip() if Path(lock).is_file() else ""
        raise ValueError(busy.replace("{pid}", holder or "?"))
    return lock
