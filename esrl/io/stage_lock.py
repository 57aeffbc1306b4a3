"""An exclusive lock on one stage-cache entry, so that parallel jobs compute a stage once.

The first jobs of a sweep start together, find the shared stage cache empty and would each
sample the same data set (the drone's takes half an hour). With the lock the first job computes
the stage while the others wait, then they load its result. ``fcntl.flock`` locks are released
by the kernel when the process dies, so a killed job never leaves a stale lock behind.
"""
from __future__ import annotations

import contextlib
import fcntl
import logging
from pathlib import Path

log = logging.getLogger(__name__)


@contextlib.contextmanager
def stage_lock(entry: Path | None):
    """Hold ``<entry>.lock`` exclusively for the block; no-op when ``entry`` is None (no cache)."""
    if entry is None:
        yield
        return
    lock_path = Path(entry).with_name(Path(entry).name + ".lock")
    try:
        lock_path.parent.mkdir(parents=True, exist_ok=True)
        f = open(lock_path, "a+b")
    except OSError as e:  # an unwritable cache is only an optimisation lost (as in _store_in_cache)
        log.warning("could not create the lock %s (%s); going on without it", lock_path, e)
        yield
        return
    with f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            log.info("another job is computing %s; waiting for it", entry.name)
            fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
