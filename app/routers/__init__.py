"""One FastAPI router per resource: sequences, annotations, models (and jobs), runs, evaluation."""

from fastapi import Request


def ctx(request: Request):
    """The shared :class:`app.server.AppContext` (a FastAPI dependency)."""
    return request.app.state.ctx
