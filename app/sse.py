"""Server-Sent Events over a job's message log (resumable with Last-Event-ID)."""

from __future__ import annotations

import asyncio
import json
from typing import AsyncIterator, Optional

from fastapi import Request
from fastapi.responses import StreamingResponse

from .jobs import Job

POLL_S = 0.1
HEARTBEAT_S = 10.0


async def job_events(job: Job, request: Request, start: int = 0) -> AsyncIterator[bytes]:
    index = start
    idle = 0.0
    yield b"retry: 1000\n\n"
    while True:
        log = job.log
        while index < len(log):
            msg = log[index]
            index += 1
            idle = 0.0
            yield f"id: {index}\nevent: {msg['event']}\ndata: {json.dumps(msg['data'], default=str)}\n\n".encode()
            if msg["event"] == "end":
                return
        if await request.is_disconnected():
            return
        await asyncio.sleep(POLL_S)
        idle += POLL_S
        if idle >= HEARTBEAT_S:
            idle = 0.0
            yield b": keep-alive\n\n"


def sse_response(job: Job, request: Request, from_id: Optional[int] = None) -> StreamingResponse:
    last = request.headers.get("last-event-id")
    start = from_id if from_id is not None else (int(last) if last and last.isdigit() else 0)
    return StreamingResponse(job_events(job, request, start), media_type="text/event-stream", headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})
