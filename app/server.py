"""The actrec web app: FastAPI + uvicorn, one router per resource, the static pages, the Rerun web viewer beside it.

``create_app(data_dir, token)`` builds the application; ``serve(host, port,
data_dir, token)`` runs it. Bound to 127.0.0.1 by default; any other host
needs a token, and with a token every write (POST/PUT/PATCH/DELETE) must
carry it (header ``X-Actrec-Token``, ``Authorization: Bearer``, or the
``actrec_token`` cookie).
"""

from __future__ import annotations

import contextlib
import hmac
import ipaddress
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Optional
from urllib.parse import urlsplit

os.environ.setdefault("RERUN_ANALYTICS", "false")

from fastapi import FastAPI, Request  # noqa: E402
from fastapi.exceptions import RequestValidationError  # noqa: E402
from fastapi.responses import FileResponse, JSONResponse, RedirectResponse  # noqa: E402
from fastapi.staticfiles import StaticFiles  # noqa: E402

from core.formats import FormatError  # noqa: E402

from .jobs import JobManager, RunService  # noqa: E402
from .rerun_sink import WebViewer  # noqa: E402
from .store import DataStore, StoreError, default_data_dir  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]
STATIC_DIR = REPO_ROOT / "static"
VOCAB_DIR = REPO_ROOT / "annotations" / "vocabularies"
TOKEN_HEADER = "x-actrec-token"
TOKEN_COOKIE = "actrec_token"
WRITE_METHODS = {"POST", "PUT", "PATCH", "DELETE"}


@dataclass
class AppContext:
    """What the routers share (``request.app.state.ctx``)."""

    store: DataStore
    jobs: JobManager
    runs: RunService
    viewer: Optional[WebViewer]
    token: Optional[str]
    vocab_dir: Path = VOCAB_DIR

    def viewer_url(self) -> Optional[str]:
        if self.viewer is None:
            return None
        try:
            return self.viewer.ensure_started()
        except RuntimeError:
            return None


def is_loopback(host: str) -> bool:
    if host in ("localhost", "localhost.localdomain"):
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _token_of(request: Request) -> Optional[str]:
    tok = request.headers.get(TOKEN_HEADER)
    if tok:
        return tok
    auth = request.headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        return auth[7:].strip()
    return request.cookies.get(TOKEN_COOKIE)


def create_app(data_dir: str | os.PathLike | None = None, token: Optional[str] = None, *, viewer_port: Optional[int] = None, max_upload_bytes: int = 2 * 1024**3, job_workers: int = 1, live_grace_s: float = 300.0) -> FastAPI:
    """Build the app over ``data_dir`` (default ``$XDG_DATA_HOME/actrec``).

    ``viewer_port``: where the Rerun web viewer is served (started on first
    use; ``0`` disables it, ``None`` picks a free port).
    """
    from .routers import annotations, evaluation, models, runs, sequences

    root = Path(data_dir) if data_dir is not None else default_data_dir()
    store = DataStore(root, max_upload_bytes=max_upload_bytes)
    jobs = JobManager(workers=job_workers)
    if viewer_port == 0:
        viewer = None
    else:
        from .jobs import free_port

        viewer = WebViewer(viewer_port or free_port())
    ctx = AppContext(store=store, jobs=jobs, runs=RunService(store, jobs, viewer, live_grace_s=live_grace_s), viewer=viewer, token=token or None)

    @contextlib.asynccontextmanager
    async def lifespan(_app: FastAPI):
        yield
        ctx.runs.close_all()
        jobs.shutdown()
        if viewer is not None:
            viewer.stop()

    app = FastAPI(
        lifespan=lifespan,
        title="actrec",
        version="1",
        description="Upload multi-camera sequences, label ground truth, run recognition (Li et al. tabletop; Hahn et al. workcell) live into the Rerun viewer, and read the evaluation. Data formats: docs/formats.md.",
    )
    app.state.ctx = ctx

    @app.middleware("http")
    async def guard_writes(request: Request, call_next):
        if request.method in WRITE_METHODS:
            origin = request.headers.get("origin")
            if origin and origin != "null":
                host = request.headers.get("host", "")
                if urlsplit(origin).netloc != host:
                    return JSONResponse({"detail": f"cross-site write refused (Origin {origin} is not this server)"}, status_code=403)
            if ctx.token is not None:
                given = _token_of(request)
                if given is None or not hmac.compare_digest(given.encode(), ctx.token.encode()):
                    return JSONResponse({"detail": "this server needs its access token for changes: send it as the X-Actrec-Token header (the page asks for it once)"}, status_code=401)
        return await call_next(request)

    @app.exception_handler(StoreError)
    async def store_error(_request: Request, exc: StoreError):
        body = {"detail": exc.message}
        if exc.detail is not None:
            body["current"] = exc.detail
        return JSONResponse(body, status_code=exc.status)

    @app.exception_handler(FormatError)
    async def format_error(_request: Request, exc: FormatError):
        return JSONResponse({"detail": str(exc)}, status_code=422)

    @app.exception_handler(RequestValidationError)
    async def validation_error(_request: Request, exc: RequestValidationError):
        parts = []
        for err in exc.errors()[:5]:
            loc = ".".join(str(p) for p in err.get("loc", ()) if p != "body")
            parts.append(f"{loc}: {err.get('msg', 'invalid')}" if loc else err.get("msg", "invalid"))
        return JSONResponse({"detail": "invalid request: " + "; ".join(parts)}, status_code=422)

    for router in (sequences.router, annotations.router, models.router, runs.router, evaluation.router):
        app.include_router(router)

    @app.get("/api/health", tags=["server"])
    def health() -> dict:
        return {"ok": True, "data_dir": str(store.root), "token_required": ctx.token is not None}

    if STATIC_DIR.is_dir():
        app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

    @app.get("/", include_in_schema=False)
    def index():
        return FileResponse(STATIC_DIR / "index.html")

    @app.get("/label/{sequence_id}", include_in_schema=False)
    def label_page(sequence_id: str):
        return FileResponse(STATIC_DIR / "label.html")

    @app.get("/evaluation", include_in_schema=False)
    def evaluation_page():
        return FileResponse(STATIC_DIR / "evaluation.html")

    @app.get("/favicon.ico", include_in_schema=False)
    def favicon():
        return RedirectResponse("/static/favicon.svg")

    return app


def serve(host: str = "127.0.0.1", port: int = 8000, data_dir: str | os.PathLike | None = None, token: Optional[str] = None, viewer_port: Optional[int] = None) -> None:
    """Run the app with uvicorn. Refuses a non-loopback host without a token."""
    import uvicorn

    token = token or os.environ.get("ACTREC_TOKEN") or None
    if not is_loopback(host) and not token:
        raise SystemExit(f"actrec serve: error: --host {host} is reachable from other machines; give --token (or ACTREC_TOKEN) so that only you can change data")
    app = create_app(data_dir, token=token, viewer_port=viewer_port)
    shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    print(f"actrec: serving {app.state.ctx.store.root} at http://{shown}:{port}/  (API reference: /docs)", file=sys.stderr, flush=True)
    uvicorn.run(app, host=host, port=port, log_level="warning")
