"""The labeling web app: one query at a time, each answer committed to the store as it arrives.

The trainer and the page meet only in the run folder:

- ``RUN/prefs.sqlite``: the :class:`~gapref.data.store.PreferenceStore`. The trainer writes pending
  queries with target ``"human"``; the page answers (and undoes) them, source ``"human"``.
- ``RUN/clips/<query_id>_a.mp4`` and ``<query_id>_b.mp4``: the query's first (left) and second
  (right) segment, rendered by the trainer. They are served by query id only.
- ``RUN/status.json`` (optional): what training is doing, e.g. ``{"phase": "waiting for
  labels", "env_step": 12000, "steps": 200000, "round": 3, "needed": 7}``.

Every ``/api/*`` and ``/clips/*`` call needs the run's token (query parameter ``token`` or
header ``X-Gapref-Token``); ``/`` and ``/static/*`` do not, since the page reads the token from
its own URL and sends it on each call.
"""

from __future__ import annotations

import contextlib
import secrets
import threading
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Generator
from pathlib import Path
from typing import Annotated, Any, Literal
from urllib.parse import quote

import uvicorn
from fastapi import FastAPI
from fastapi import Path as PathParam
from fastapi import Query as QueryParam
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.requests import Request

from gapref.data.store import PreferenceStore
from gapref.rundir import RunDir
from gapref.types import MAX_LABELER_CHARS
from gapref.web.bodies import SQLITE_MAX_INT, AnswerBody, UndoBody, validation_sentence
from gapref.web.hosts import check_host
from gapref.web.page import LabelingPage

STATIC_DIR = Path(__file__).parent / "static"
TOKEN_HEADER = "X-Gapref-Token"
_MISSING_TOKEN = "missing token: open the URL that gapref printed (it ends with ?token=...)"
_WRONG_TOKEN = (
    "the token is wrong for this run: open the URL that gapref printed (it ends with ?token=...)."
)


def _token_matches(given: str, token: str) -> bool:
    # Bytes, because compare_digest refuses str with non-ASCII characters.
    return secrets.compare_digest(given.encode(), token.encode())


def create_app(
    run_dir: Path,
    token: str,
    task: str,
    store: PreferenceStore | None = None,
    second_opinions: float = 0.0,
) -> FastAPI:
    """The labeling app for the run in ``run_dir``, answering only calls that carry ``token``.

    ``second_opinions``: the share of answered queries served once more, to a second person,
    for their agreement (:mod:`gapref.data.second_opinions`); 0 serves each query to one person.

    ``store``: the run's store when this process already holds it (the trainer serving the
    page from a thread): one store per process, see :mod:`gapref.data.store`. Otherwise the store
    is opened now (so a bad store fails here, with its own sentence) and closed when the app
    shuts down; an app serves once.

    Three parts: the page's answers (:class:`~gapref.web.page.LabelingPage`, plain methods),
    the guard every call passes (:func:`guard`: the token, one-sentence errors) and the routes
    (:func:`routes`: HTTP onto the page's methods).

    Raises:
        ValueError: if ``run_dir`` is not a folder or ``token`` is empty.
        StoreError: if ``run_dir/prefs.sqlite`` is not a usable preference store.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ValueError(
            f"run folder {run_dir} does not exist; pass the folder of a gapref train run."
        )
    if not token:
        raise ValueError("the token is empty; pass a token (or None to serve() for a new one).")
    rundir = RunDir(run_dir)
    owns_store = store is None
    opened = store if store is not None else PreferenceStore(rundir.prefs)
    page = LabelingPage(opened, rundir, task, token, second_opinions)

    @contextlib.asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        try:
            yield
        finally:
            if owns_store:  # the trainer closes its own
                opened.close()  # every answer was committed as it arrived

    # No /docs: the API is the page's, and every route but the page needs the token anyway.
    app = FastAPI(
        title="gapref labeling", lifespan=lifespan, docs_url=None, redoc_url=None, openapi_url=None
    )
    app.state.store = opened
    app.state.run_dir = run_dir
    guard(app, token, run_dir)
    routes(app, page)
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    return app


def guard(app: FastAPI, token: str, run_dir: Path) -> None:
    """What every call passes: the run's token on ``/api`` and ``/clips`` (401 without,
    403 wrong), and errors as one sentence (a full disk 507, a bad request 422)."""

    @app.middleware("http")
    async def require_token(
        request: Request, call_next: Callable[[Request], Awaitable[Response]]
    ) -> Response:
        # A middleware rather than a dependency, so the token is checked before the body is
        # read: a caller without it learns nothing, not even whether its JSON was valid.
        if request.url.path.startswith(("/api", "/clips")):
            given = request.headers.get(TOKEN_HEADER) or request.query_params.get("token")
            if not given:
                return JSONResponse({"detail": _MISSING_TOKEN}, status_code=401)
            if not _token_matches(given, token):
                return JSONResponse({"detail": _WRONG_TOKEN}, status_code=403)
        return await call_next(request)

    @app.exception_handler(OSError)
    async def disk_trouble(request: Request, exc: OSError) -> JSONResponse:
        # The store turns a full disk into OSError; the transaction was rolled back whole.
        where = exc.filename or run_dir
        return JSONResponse(
            {
                "detail": f"the answer was not stored: {exc.strerror or exc} at {where}; free "
                "space there, then answer again (every earlier answer is kept)."
            },
            status_code=507,
        )

    @app.exception_handler(RequestValidationError)
    async def one_sentence(request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse(
            {"detail": validation_sentence(exc.errors(), request.url.path)}, status_code=422
        )


def routes(app: FastAPI, page: LabelingPage) -> None:
    """The page's HTTP routes, each one call of ``page``.

    Plain ``def`` endpoints: FastAPI runs them in its thread pool, so a store commit (an
    fsync) never blocks the event loop. The store is thread-safe."""

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", media_type="text/html")

    @app.get("/api/next")
    def next_query(
        labeler: Annotated[str, QueryParam(max_length=MAX_LABELER_CHARS)] = "",
    ) -> dict[str, Any]:
        """This person's query (:mod:`gapref.web.leases`) and clip URLs, or ``query_id: None``."""
        return page.next_query(labeler)

    @app.get("/api/status")
    def status() -> dict[str, Any]:
        """Label counts, the person's seconds so far and ``status.json``."""
        return page.status()

    @app.get("/clips/{query_id}/{side}")
    def clip(
        query_id: Annotated[int, PathParam(ge=0, le=SQLITE_MAX_INT)],
        side: Literal["a", "b"],
    ) -> FileResponse:
        """The query's first (``a``, left) or second (``b``, right) clip."""
        return FileResponse(page.clip(query_id, side), media_type="video/mp4")

    @app.post("/api/answer")
    def answer(body: AnswerBody) -> dict[str, Any]:
        """Store the person's answer, committed before this returns; the first answer is kept."""
        return page.answer(body.query_id, body.choice, body.seconds, body.labeler)

    @app.post("/api/undo")
    def undo(body: UndoBody) -> dict[str, Any]:
        """Reopen the person's own answer: it stays in the store as inactive history."""
        return page.undo(body.query_id, body.labeler)


def page_url(host: str, port: int, token: str) -> str:
    """The URL a person opens to label, token included."""
    shown = f"[{host}]" if ":" in host else host
    return f"http://{shown}:{port}/?token={quote(token, safe='')}"


def serve(
    run_dir: Path,
    host: str = "127.0.0.1",
    port: int = 8765,
    token: str | None = None,
    task: str = "",
    allow_remote: bool = False,
    second_opinions: float = 0.0,
) -> None:
    """Serve the labeling page for ``run_dir`` until Ctrl-C; prints the URL to open.

    Raises:
        ConfigError (a ValueError): if ``host`` is not loopback and ``allow_remote`` is
            False, or ``port`` is not a port.
    """
    check_host(host, port, allow_remote)
    token = token or secrets.token_urlsafe(16)
    app = create_app(Path(run_dir), token, task, second_opinions=second_opinions)
    print(f"Label at {page_url(host, port, token)}", flush=True)
    uvicorn.run(app, host=host, port=port, log_level="warning")


class _ThreadServer(uvicorn.Server):
    """A uvicorn server for a background thread: Ctrl-C stays with the trainer's main thread."""

    def install_signal_handlers(self) -> None:  # uvicorn before 0.29
        pass

    @contextlib.contextmanager
    def capture_signals(self) -> Generator[None, None, None]:  # uvicorn 0.29 and later
        yield


def run_in_thread(
    run_dir: Path,
    host: str = "127.0.0.1",
    port: int = 8765,
    token: str | None = None,
    task: str = "",
    allow_remote: bool = False,
    start_timeout: float = 10.0,
    store: PreferenceStore | None = None,
    second_opinions: float = 0.0,
) -> tuple[uvicorn.Server, threading.Thread]:
    """Serve the labeling page from a daemon thread; returns once it accepts connections.

    Pass the process's ``store`` when it holds the run's store already (see
    :func:`create_app`). Stop it with :func:`stop` (or ``server.should_exit = True``).

    Raises:
        ConfigError (a ValueError): if ``host`` is not loopback and ``allow_remote`` is
            False, or ``port`` is not a port.
        RuntimeError: if the server did not start (the port is in use, say).
    """
    check_host(host, port, allow_remote)
    token = token or secrets.token_urlsafe(16)
    app = create_app(Path(run_dir), token, task, store, second_opinions)
    server = _ThreadServer(uvicorn.Config(app, host=host, port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, name="gapref-labeling-page", daemon=True)
    thread.start()
    deadline = time.monotonic() + start_timeout
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            server.should_exit = True
            raise RuntimeError(
                f"the labeling page could not start on {host}:{port}; is the port in use? "
                "Pass another --port."
            )
        time.sleep(0.02)
    return server, thread


def stop(server: uvicorn.Server, thread: threading.Thread, timeout: float = 5.0) -> None:
    """Ask the server from :func:`run_in_thread` to exit and wait for its thread."""
    server.should_exit = True
    thread.join(timeout)
