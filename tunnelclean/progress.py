"""Progress from inside a long step (the slabs of one tile's inference): the step calls
:func:`report` as it goes; whoever runs it receives the counts through :func:`reporting`, a
context variable (nothing global, no handler in library code; a step that nobody watches pays one
lookup per call)."""
from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from contextvars import ContextVar

__all__ = ["report", "reporting", "current_sink"]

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
