"""Pushes to viser from the app's threads never touch the event loop's waiters off its thread."""

import asyncio
import collections
import threading

import pytest

from hmc_app.teleop.loop_safe_event import LoopSafeEvent, install


class _Waiters(collections.deque):
    """The event's waiters, refusing to be walked from any thread but the loop's."""

    loop_thread: threading.Thread | None = None

    def __iter__(self):
        if threading.current_thread() is not self.loop_thread:
            raise AssertionError("the event's waiters were walked off the event loop's thread")
        return super().__iter__()


@pytest.fixture
def loop():
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    yield loop, thread
    loop.call_soon_threadsafe(loop.stop)
    thread.join(5)
    loop.close()


def test_a_message_pushed_from_another_thread_wakes_the_sender_from_the_loop(loop):
    from viser._messages import SetSceneNodeVisibilityMessage
    from viser.infra._async_message_buffer import AsyncMessageBuffer

    loop, thread = loop
    install()
    install()  # twice is once
    buffer = AsyncMessageBuffer(loop, persistent_messages=False)
    event = buffer.message_event
    assert isinstance(event, LoopSafeEvent) and event.owner is loop
    waiters = _Waiters()
    waiters.loop_thread = thread
    event._waiters = waiters  # type: ignore[attr-defined]
    registered = threading.Event()

    async def sender() -> bool:
        task = asyncio.ensure_future(event.wait())
        await asyncio.sleep(0)  # the waiter is in the deque now
        registered.set()
        return await asyncio.wait_for(task, 5.0)

    woke = asyncio.run_coroutine_threadsafe(sender(), loop)
    assert registered.wait(5.0)
    # a real push from this (non-loop) thread, as the page's render thread makes them
    buffer.push(SetSceneNodeVisibilityMessage(name="/x", visible=False))
    assert woke.result(5.0) is True
    assert buffer.message_counter == 1


def test_set_acts_only_on_its_own_loops_thread(loop):
    loop, _ = loop
    event = LoopSafeEvent(loop)
    event.set()  # from this thread: nothing
    assert not event.is_set()
    asyncio.run_coroutine_threadsafe(_set(event), loop).result(5.0)
    assert event.is_set()
    other = asyncio.new_event_loop()
    try:
        stranger = LoopSafeEvent(loop)
        other.run_until_complete(_set(stranger))  # another loop's thread: nothing either
        assert not stranger.is_set()
    finally:
        other.close()


async def _set(event: asyncio.Event) -> None:
    event.set()
