"""Messages pushed to viser from the app's own threads without racing viser's event loop.

viser's message buffer (`viser.infra._async_message_buffer.AsyncMessageBuffer`) wakes the
coroutines that send a tab its messages through an `asyncio.Event`. On every push it sets
that event twice: directly, from whichever thread pushed (the page's render, operator and
loop threads), and through the event loop (`call_soon_threadsafe`). `asyncio.Event` is not
thread-safe: the direct `set()` walks the event's waiters while the loop's thread may be
adding one. An hour's soak of the page raised "deque mutated during iteration" in the render
thread once. The waiter being added is then never woken, and since the flag is already set,
later pushes do not wake it either: that tab's messages stop until it reconnects.

`LoopSafeEvent.set()` does its work only on the thread of the loop it belongs to and does
nothing elsewhere. Nothing is lost, since the buffer's own loop-side `set()` follows every
push (and every atomic block's end). `install()` gives every message buffer created from
then on such an event. Call it before a `viser.ViserServer` is made.
"""

from __future__ import annotations

import asyncio

__all__ = ["LoopSafeEvent", "install"]


class LoopSafeEvent(asyncio.Event):
    """An `asyncio.Event` whose `set()` acts only on the thread running `loop`."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        super().__init__()
        self.owner = loop

    def set(self) -> None:
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:  # not on an event loop's thread
            return
        if running is self.owner:
            super().set()


def install() -> None:
    """Make every viser message buffer created from now on wake its senders through a
    `LoopSafeEvent` (idempotent)."""
    from viser.infra._async_message_buffer import AsyncMessageBuffer

    if getattr(AsyncMessageBuffer, "_hmc_loop_safe", False):
        return
    made = AsyncMessageBuffer.__init__

    def __init__(self, *args, **kwargs) -> None:
        made(self, *args, **kwargs)
        self.message_event = LoopSafeEvent(self.event_loop)

    AsyncMessageBuffer.__init__ = __init__
    setattr(AsyncMessageBuffer, "_hmc_loop_safe", True)  # noqa: B010 (a mark on a class not ours)
