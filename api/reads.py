"""Reads of run files off the event loop: a few threads at most, a timeout, 503 when busy.

A read waits for a slot without holding a thread (it polls from the event loop), so
however many downloads wait, the thread pool stays free for ``/health`` and the
records; a read that gets no slot within ``read_timeout_s`` is answered 503 with
``Retry-After``. Inside its thread a read waits for the trajectory's locks at most that
long again (:mod:`sphflow.trajectory`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import AsyncIterator, Callable, Iterator

import anyio
from fastapi import Request

from api.errors import ServiceError

_SLOTS_LOCK = threading.Lock()


def _slots(request: Request) -> threading.BoundedSemaphore:
    state = request.app.state
    with _SLOTS_LOCK:
        if getattr(state, "read_slots", None) is None:
            state.read_slots = threading.BoundedSemaphore(state.settings.read_threads)
    return state.read_slots


async def off_thread(request: Request, fn: Callable, *args):
    """``fn(*args)`` in a worker thread once a read slot is free; 503 when none frees in time."""
    slots = _slots(request)
    timeout = request.app.state.settings.read_timeout_s
    deadline = time.monotonic() + timeout
    while not slots.acquire(blocking=False):
        if time.monotonic() >= deadline:
            raise ServiceError(503, "reads.busy", f"every read slot stayed busy for {timeout:g} s; retry shortly",
                               {"Retry-After": "2"})
        await anyio.sleep(0.02)
    try:
        return await anyio.to_thread.run_sync(fn, *args)
    finally:
        slots.release()


async def chunks(request: Request, it: Iterator[bytes]) -> AsyncIterator[bytes]:
    """The chunks of a blocking iterator, each produced by :func:`off_thread`."""
    while (chunk := await off_thread(request, next, it, None)) is not None:
        yield chunk
