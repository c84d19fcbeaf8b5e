"""The asyncio side of the live streams: ``async for result in client.subscribe(id)``.
Each wait runs in a worker thread (``asyncio.to_thread``) for a bounded time, so that a
cancelled task leaves no thread waiting for long."""

import asyncio

_WAIT = 0.25  # s: the longest a worker thread waits before the task looks again


async def anext(stream):
    while True:
        ended, item = await asyncio.to_thread(stream._poll, _WAIT)
        if ended:
            raise StopAsyncIteration
        if item is not None:
            return item
