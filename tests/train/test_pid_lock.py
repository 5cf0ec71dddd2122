"""`take_pid_lock`: one holder at a time, even when processes race for it (issue 28 item 13: the
lock used to be created before its pid was written, so a racing process read it empty, took it
as stale and both held it)."""

import multiprocessing as mp
import os
import time
from pathlib import Path

from eon.locks import release_pid_lock, take_pid_lock


def _contend(path: str, takes: int, log: str, start_at: float) -> None:
    """From ``start_at`` (time.time()), try the lock until it was taken ``takes`` times (or 30 s
    passed); log each holding interval."""
    time.sleep(max(start_at - time.time(), 0.0))  # both processes start racing together
    held, deadline = [], time.monotonic() + 30
    while len(held) < takes and time.monotonic() < deadline:
        if take_pid_lock(Path(path)):
            start = time.monotonic()
            time.sleep(0.001)
            held.append((start, time.monotonic()))
            release_pid_lock(Path(path))
    Path(log).write_text("\n".join(f"{a} {b}" for a, b in held))


def test_racing_processes_never_hold_the_lock_together(tmp_path):
    context = mp.get_context("spawn")
    logs = [tmp_path / f"held{i}.txt" for i in range(2)]
    workers = [context.Process(target=_contend, args=(str(tmp_path / "run.lock"), 40, str(log), time.time() + 3)) for log in logs]
    for w in workers:
        w.start()
    for w in workers:
        w.join(60)
        assert w.exitcode == 0
    intervals = sorted(tuple(map(float, line.split())) for log in logs for line in log.read_text().splitlines())
    # both really competed and took it many times (a fixed number of tries was not: a process whose
    # tries all fell while the other held the lock took it 27 times in 600 tries once)
    assert all(len(log.read_text().splitlines()) == 40 for log in logs)
    overlaps = sum(1 for (_, end), (start, _) in zip(intervals, intervals[1:]) if start < end)
    assert overlaps == 0


def test_a_live_holder_keeps_it_and_a_dead_ones_lock_is_taken_over(tmp_path):
    lock = tmp_path / "run.lock"
    context = mp.get_context("spawn")
    ready = context.Event()
    holder = context.Process(target=_hold_until_killed, args=(str(lock), ready))
    holder.start()
    assert ready.wait(30)
    assert not take_pid_lock(lock)  # held by a live process
    assert lock.read_text().strip() == str(holder.pid)
    holder.kill()  # killed: the kernel drops its flock; the file with its pid stays behind
    holder.join(30)
    assert lock.exists() and take_pid_lock(lock)
    assert lock.read_text().strip() == str(os.getpid())
    assert take_pid_lock(lock)  # this process holds it: taken again
    release_pid_lock(lock)
    assert not lock.exists()


def _hold_until_killed(path, ready):
    # sleeps rather than waiting on a shared event: a process killed inside an event's wait can
    # leave the event's lock taken, and the parent would then block on it forever
    assert take_pid_lock(Path(path))
    ready.set()
    time.sleep(60)
