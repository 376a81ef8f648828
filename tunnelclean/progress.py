"""Progress from inside a long step (the slabs of one tile's inference): the step calls
:func:`report` as it goes; whoever runs it receives the counts through :func:`reporting`, a
context variable (nothing global, no handler in library code; a step that nobody watches pays one
lookup per call)."""
from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from contextvars import ContextVar

__all__ = ["report", "reporting", "current_sink", "counted_within"]

_SINK: ContextVar[Callable[[int, int], None] | None] = ContextVar("tunnelclean_progress",
                                                                 default=None)


def report(done: int, total: int) -> None:
    """``done`` of ``total`` items of the current step are finished."""
    sink = _SINK.get()
    if sink is not None:
        sink(done, total)


def current_sink() -> Callable[[int, int], None] | None:
    """Where :func:`report` calls go now (a runner that relays reports made elsewhere, e.g. in
    worker processes, passes them on to it)."""
    return _SINK.get()


@contextlib.contextmanager
def reporting(sink: Callable[[int, int], None] | None) -> Iterator[None]:
    """Within the block, :func:`report` calls go to ``sink`` (None: nowhere)."""
    token = _SINK.set(sink)
    try:
        yield
    finally:
        _SINK.reset(token)


@contextlib.contextmanager
def counted_within(before: int, after: int = 0) -> Iterator[None]:
    """Within the block, :func:`report` calls reach the current sink as part of one longer
    count: ``before`` items already done ahead of the block, ``after`` still to come behind it
    (one bar over several passes, never back at 0)."""
    outer = _SINK.get()
    sink = None if outer is None else (lambda d, t: outer(before + d, before + t + after))
    with reporting(sink):
        yield
