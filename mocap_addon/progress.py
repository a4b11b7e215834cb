"""Driving the long-work generators (``Iterator[Progress]`` that *return* their result).

The same solver generator serves the modal operators (one step per timer tick), the blocking batch
loop and the tests; :func:`drive` is the blocking loop.
"""
from __future__ import annotations


def drive(gen, on_progress=None):
    """Run ``gen`` to the end, calling ``on_progress(item)`` for each yielded item; return its value."""
    while True:
        try:
            item = next(gen)
        except StopIteration as stop:
            return stop.value
        if on_progress is not None:
            on_progress(item)
