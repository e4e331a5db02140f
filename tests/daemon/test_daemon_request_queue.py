"""The control thread's request queue (daemon/request_queue.py): a burst of requests starts
a few per event-loop turn, in order, and a timer that fell due runs between them."""

import asyncio

import pytest

from handbus.daemon.request_queue import REQUESTS_PER_TURN, RequestQueue


def test_a_burst_starts_in_order_a_few_per_turn_with_a_due_timer_in_between():
    async def scenario():
        order: list = []
        loop = asyncio.get_running_loop()
        queue = RequestQueue(order.append, per_turn=2)
        # The tick's stand-in: a callback that is ready as soon as the loop polls again.
        loop.call_soon(lambda: None)
        for i in range(7):
            queue.put(i)
        # A reader-style event becoming ready while the burst waits: the timer fires once the
        # first turn is over; it must not wait for all seven.
        loop.call_later(0, order.append, "tick")
        while len(queue) or "tick" not in order:
            await asyncio.sleep(0)
        return order

    order = asyncio.run(scenario())
    assert [x for x in order if x != "tick"] == list(range(7))
    assert order.index("tick") <= 4, order        # behind at most two turns of two, not all seven


def test_per_turn_bound_holds_for_every_turn():
    async def scenario():
        turns: list[list] = [[]]
        loop = asyncio.get_running_loop()
        queue = RequestQueue(lambda item: turns[-1].append(item))
        stop = False

        def mark_turn():            # runs once per turn: closes this turn's list
            if not stop:
                turns.append([])
                loop.call_soon(mark_turn)
        loop.call_soon(mark_turn)
        for i in range(25):
            queue.put(i)
        while len(queue):
            await asyncio.sleep(0)
        stop = True
        return turns

    turns = asyncio.run(scenario())
    started = [x for t in turns for x in t]
    assert started == list(range(25))
    assert max(len(t) for t in turns) <= REQUESTS_PER_TURN


def test_take_all_hands_back_what_did_not_start():
    async def scenario():
        started: list = []
        queue = RequestQueue(started.append, per_turn=1)
        for i in range(5):
            queue.put(i)
        await asyncio.sleep(0)
        await asyncio.sleep(0)
        left = queue.take_all()
        for _ in range(5):
            await asyncio.sleep(0)
        return started, left

    started, left = asyncio.run(scenario())
    assert sorted(started + left) == list(range(5))
    assert left and len(started) < 5


def test_per_turn_must_be_positive():
    with pytest.raises(ValueError, match="per_turn"):
        RequestQueue(lambda _: None, per_turn=0)
