"""The FastAPI app: `create_app(settings)` builds everything; the lifespan loads the model.

``uvicorn service.app:create_app --factory`` (``make serve``) reads the ``UHMR_*`` environment.
The model loads in the background so /health answers at once; /ready turns 200 after the
model is loaded and a warm-up batch has run.
"""

import asyncio
import logging
import os
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

# OpenCV reads its decoder caps once, at import; images are decoded by Pillow, but keep cv2's
# own cap far below its default of 2^30 pixels in case anything hands it a file.
os.environ.setdefault("OPENCV_IO_MAX_IMAGE_PIXELS", str(64 * 1024 * 1024))
# The forward pass shares the cores with decoding and HTTP threads: idle OpenMP workers must
# sleep, not spin (on 2 shared cores: 4-5x less server CPU per view). Read when torch first loads,
# which under uvicorn is after this module (the model loads in the lifespan).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from functools import partial  # noqa: E402

from fastapi import FastAPI  # noqa: E402
from starlette.middleware.cors import CORSMiddleware  # noqa: E402

from model import __version__  # noqa: E402
from service.admission import Admission  # noqa: E402
from service.batching import Batcher  # noqa: E402
from service.door import REQUEST_ID_HEADER, Door  # noqa: E402
from service.errors import install_error_handlers  # noqa: E402
from service.forecast import Forecast, usable_cores  # noqa: E402
from service.metrics import Metrics  # noqa: E402
from service.pipeline import forward  # noqa: E402
from service.routes import health, pages, reconstruct  # noqa: E402
from service.scheduling import DeadlinePool  # noqa: E402
from service.settings import Settings  # noqa: E402
from service.state import ServiceState  # noqa: E402
from service.warmup import seed_forecast  # noqa: E402

logger = logging.getLogger("service")


def _load(state: ServiceState) -> None:
    """Build the predictor and run the warm-up batch (on the inference thread)."""
    import torch

    from model.inference import Predictor

    s = state.settings
    if s.torch_threads is not None:
        torch.set_num_threads(s.torch_threads)
    predictor = Predictor.from_spec(s.model_spec())
    info = predictor.loaded.describe()
    if info["warning"]:
        logger.warning("!" * 80)
        logger.warning("SERVING %s", info["warning"])
        logger.warning("!" * 80)
    # the forward pass keeps torch's intra-op threads busy on a CPU; a GPU's host thread waits
    state.admission.forecast.forward_cores = (torch.get_num_threads()
                                              if predictor.device.type == "cpu" else 1)
    if s.warmup:
        predictor.warm_up()
        _warm_up_exports(predictor.body)
    state.model_info = info
    state.predictor = predictor
    if s.warmup:
        seed_forecast(state, predictor)


def _warm_up_exports(body: object) -> None:
    """Fit the rigged GLB's skin influences once now (1-2 s of CPU for the default body;
    `model.export.influences` caches them per body), not in the first rigged request."""
    from model.body.smpl import SMPL
    from model.export.influences import fitted_influences

    if isinstance(body, SMPL):
        fitted_influences(body)


async def _load_in_background(state: ServiceState) -> None:
    try:
        await state.batcher.run_on_worker_thread(lambda: _load(state))
    except Exception as e:
        state.load_error = f"{type(e).__name__}: {e}"
        logger.exception("the model failed to load; /ready stays 503")
        return
    state.ready = True
    state.metrics.describe_service(__version__, state.model_info, state.settings.precision)
    loaded = state.predictor.loaded if state.predictor is not None else None
    logger.info("model ready: %s weights, %s", state.model_info.get("weights"),
                loaded.checkpoint if loaded and loaded.checkpoint else "no checkpoint")


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    state: ServiceState = app.state.uhmr
    state.batcher.start()
    state.loader = asyncio.get_running_loop().create_task(_load_in_background(state))
    try:
        yield
    finally:
        state.ready = False
        if state.loader is not None and not state.loader.done():
            state.loader.cancel()
        await state.batcher.stop()
        state.prepare_pool.shutdown(wait=False, cancel_futures=True)
        state.predictor = None


def create_app(settings: Settings | None = None) -> FastAPI:
    """The service app; `settings` defaults to the ``UHMR_*`` environment."""
    settings = settings if settings is not None else Settings()
    metrics = Metrics()
    metrics.describe_service(__version__, {}, settings.precision)
    state = ServiceState(
        settings=settings,
        metrics=metrics,
        prepare_pool=DeadlinePool(settings.prepare_threads, name="uhmr-prepare"),
        admission=Admission(
            max_requests=settings.max_inflight_requests, max_views=settings.max_inflight_views,
            max_bytes=settings.max_inflight_bytes, timeout_s=settings.request_timeout_s,
            retry_after_s=settings.retry_after_s, max_waiting=settings.max_waiting_requests,
            forecast=Forecast(cores=usable_cores(), prepare_threads=settings.prepare_threads),
            metrics=metrics),
    )
    state.batcher = Batcher(
        run_batch=partial(forward, state),
        max_batch_views=settings.max_batch_views,
        max_delay_s=settings.max_batch_delay_ms / 1000.0,
        max_queued_views=settings.max_queued_views,
        metrics=metrics,
    )
    app = FastAPI(
        title="U-HMR service",
        summary="Human mesh recovery from any number of uncalibrated views",
        description=(
            "POST the views of one person as multipart `images` (JPEG, PNG or WebP) with "
            "optional `boxes`; get SMPL parameters shared by all views, per-view cameras "
            "and a GLB mesh. Concurrent requests are batched into shared forward passes."
        ),
        version=__version__,
        lifespan=lifespan,
        docs_url=None,  # /docs and /redoc come from service.routes.pages, with local assets
        redoc_url=None,
        # multipart parsing: one file over the limit still parses, so it gets a clear 422
        form_limits={"max_files": settings.max_views + 1,
                     "max_part_size": settings.max_boxes_bytes},
    )
    app.state.uhmr = state
    install_error_handlers(app)
    app.include_router(health.router)
    app.include_router(reconstruct.router)
    app.include_router(pages.router)
    app.mount("/static", pages.static_files(), name="static")
    # The one door (service.door): every request's id and last-resort 500; for /reconstruct the
    # count of answers, admission, the deadline and the body cap.
    app.add_middleware(Door, admission=state.admission, batcher=state.batcher, metrics=metrics,
                       max_request_bytes=settings.max_request_bytes)
    if settings.cors_origins:
        # Outermost: preflights are answered before admission or auth, and every answer
        # (a door's 429, a 401) carries the CORS headers a browser needs to read it.
        app.add_middleware(
            CORSMiddleware, allow_origins=list(settings.cors_origins),
            allow_methods=["GET", "POST"],
            allow_headers=["Authorization", "Accept", "Content-Type", REQUEST_ID_HEADER],
            expose_headers=[REQUEST_ID_HEADER, "Retry-After", "X-UHMR-Queue-Ms",
                            "X-UHMR-Inference-Ms", "X-UHMR-Total-Ms", "X-UHMR-Batch-Requests",
                            "X-UHMR-Batch-Views"],
            max_age=600)
    return app
