"""The service as a Ray Serve ingress deployment: one app, one model and one batcher per replica.

    serve run deploy/ray/serve_config.yaml        # or: serve run service.ray_serve:app

Each replica builds its own app with `service.app.create_app` (so its `Settings` come from the
``UHMR_*`` environment of that replica, e.g. a config file's ``runtime_env.env_vars``), and Serve
runs the app's lifespan inside the replica: Serve 2.60 wraps an ingress app in uvicorn's
``LifespanOn``, starting it once the constructor has returned and shutting it down in the
replica's ``__del__``. So the batcher starts and the model loads exactly as under uvicorn.

The app is handed to Serve late (``@serve.ingress()`` with ``__serve_build_asgi_app__``) rather
than as ``@serve.ingress(create_app())``: an app object would be built at import time in the
process that imports this module, and pickled, thread pools and all, into every replica.

Readiness: `UHMRReplica.check_health` asks the app's own ``/ready`` handler. Serve calls it
once before the replica takes traffic, so that first call waits for the model to load (a
replica is not routed to while loading), then every ``health_check_period_s``; a replica whose
model failed to load fails it and Serve replaces it. Shutdown: Serve stops routing to the
replica, waits for its requests (up to ``graceful_shutdown_timeout_s``), then the lifespan's
exit stops the batcher; `UHMRReplica.__del__` makes sure of it.

This is the only module that imports ``ray`` (``pip install -e '.[ray]'``); nothing else in
``service`` or ``model`` imports it. docs/ray_serve.md has the config and its figures.
"""

import asyncio
import logging

from fastapi import FastAPI
from ray import serve
from starlette.requests import Request

from service.app import create_app
from service.routes import health
from service.state import ServiceState

logger = logging.getLogger("service.ray_serve")

# Defaults of the deployment; deploy/ray/serve_config.yaml overrides them per cluster.
GRACEFUL_SHUTDOWN_TIMEOUT_S = 70.0  # > UHMR_REQUEST_TIMEOUT_S (60): a queued request finishes


class ReplicaNotReady(RuntimeError):
    """The replica's app is not ready (the model failed to load or the app is stopping)."""


class UHMRReplica:
    """One replica: the FastAPI app of `create_app` with the ``UHMR_*`` environment."""

    def __init__(self) -> None:
        self.service_app: FastAPI = create_app()

    def __serve_build_asgi_app__(self) -> FastAPI:
        """Serve's hook for an app built in the replica; its lifespan runs after this."""
        return self.service_app

    @property
    def state(self) -> ServiceState:
        state: ServiceState = self.service_app.state.uhmr
        return state

    async def check_health(self) -> None:
        """Raise unless ``GET /ready`` would answer 200; wait while the model is loading.

        The answer comes from the app's own handler (`service.routes.health.ready`), so Serve
        and a load balancer probing ``/ready`` agree.
        """
        loader = self.state.loader
        if loader is not None and not loader.done():
            # The first check, before the replica takes traffic: wait for the load (the loader
            # itself records failures in `load_error`, it does not raise).
            await asyncio.shield(loader)
        response = await health.ready(Request({"type": "http", "app": self.service_app,
                                               "headers": []}))
        if response.status_code != 200:
            raise ReplicaNotReady(bytes(response.body).decode())

    async def __del__(self) -> None:
        """After the lifespan's exit (which stops the batcher): make sure it is stopped."""
        if not hasattr(self, "service_app"):  # the constructor failed
            return
        state = self.state
        state.ready = False
        await state.batcher.stop()
        state.prepare_pool.shutdown(wait=False, cancel_futures=True)
        logger.info("replica stopped")


# Written out rather than as class decorators, which mypy does not apply to the class.
UHMRDeployment = serve.deployment(
    name="uhmr",
    # = UHMR_MAX_INFLIGHT_REQUESTS: Serve lets through as many requests as the app admits at
    # once, so the batcher can pack them; beyond it requests wait in Serve's queue.
    max_ongoing_requests=64,
    ray_actor_options={"num_cpus": 1},
    health_check_period_s=10.0,
    health_check_timeout_s=30.0,
    graceful_shutdown_wait_loop_s=2.0,
    graceful_shutdown_timeout_s=GRACEFUL_SHUTDOWN_TIMEOUT_S,
)(serve.ingress()(UHMRReplica))

app = UHMRDeployment.bind()  # the import path of deploy/ray/serve_config.yaml
