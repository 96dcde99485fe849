"""One process-wide switch for the caches that pay only when several consumers in one process use
the same results: a lockstep run, whose nodes, collector and evaluation share one process (the
codec's decoded messages, a reference's samples). In a node's own process each result is used once,
and kept objects only live long enough for the cyclic GC to walk them (collections of 0.8–1.7 ms
in a 1 kHz controller), so the caches keep nothing there.

``shared_in_process()`` turns the switch on while inside (nested and threaded holders count: a Dask
worker runs lockstep cells in threads); when the last holder leaves, every cache registered with
``on_release`` drops what it kept. ``sharing()``: whether the switch is on now.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable, Iterator

_holders = 0
_lock = threading.Lock()
_releases: list[Callable[[], None]] = []


def sharing() -> bool:
    """Whether results may be kept for other consumers in this process (a lockstep run is on)."""
    return _holders > 0


def on_release(drop: Callable[[], None]) -> Callable[[], None]:
    """Register a cache's ``drop`` (called when the last holder of ``shared_in_process`` leaves)."""
    _releases.append(drop)
    return drop


@contextlib.contextmanager
def shared_in_process() -> Iterator[None]:
    """Keep shared results while inside (module docstring)."""
    global _holders
    with _lock:
        _holders += 1
    try:
        yield
    finally:
        with _lock:
            _holders -= 1
            if _holders == 0:
                for drop in _releases:
                    drop()
