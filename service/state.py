"""What one app instance holds: settings, metrics, the batcher, the predictor once loaded."""

import asyncio
import hmac
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Annotated, Any

from fastapi import Request, Security
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from service.admission import Admission
from service.errors import ServiceError
from service.metrics import Metrics
from service.scheduling import DeadlinePool
from service.settings import Settings

if TYPE_CHECKING:
    from model.inference import Predictor, PreparedRequest, Reconstruction
    from service.batching import Batcher
    from service.forecast import Spent


@dataclass
class ServiceState:
    """Created by `service.app.create_app`; the lifespan fills in the predictor."""

    settings: Settings
    metrics: Metrics
    prepare_pool: DeadlinePool
    admission: Admission
    batcher: "Batcher[PreparedRequest, tuple[Reconstruction, Spent]]" = field(init=False)
    predictor: "Predictor | None" = None
    model_info: dict[str, Any] = field(default_factory=dict)
    ready: bool = False
    load_error: str | None = None
    loader: "asyncio.Task[None] | None" = None


def get_state(request: Request) -> ServiceState:
    state: ServiceState = request.app.state.uhmr
    return state


# The OpenAPI document's security scheme; FastAPI only parses the header here (auto_error off),
# `require_api_key` decides.
BEARER = HTTPBearer(auto_error=False, scheme_name="ApiKey",
                    description="an API key of UHMR_API_KEYS as `Authorization: Bearer <key>` "
                                "(needed only where UHMR_API_KEYS is set)")


def require_api_key(
        request: Request,
        credentials: Annotated[HTTPAuthorizationCredentials | None, Security(BEARER)]) -> None:
    """401 unless ``Authorization: Bearer <key>`` names a configured key (none = open)."""
    keys = get_state(request).settings.api_keys
    if not keys:
        return
    token = credentials.credentials.strip() if credentials is not None else ""
    if token:
        # compare against every key so the timing does not reveal which one matched
        matched = [hmac.compare_digest(token.encode(), k.encode()) for k in keys]
        if any(matched):
            return
    get_state(request).metrics.rejections.labels(reason="unauthorized").inc()
    raise ServiceError(401, "unauthorized", "send a valid API key as 'Authorization: Bearer "
                       "<key>'", "Authorization", headers={"WWW-Authenticate": "Bearer"})
