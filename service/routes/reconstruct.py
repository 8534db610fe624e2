"""POST /reconstruct: multipart views (+ optional boxes) -> body, cameras and GLB.

The route names the request's fields for FastAPI and OpenAPI and hands them to
`service.pipeline.run`, whose module doc lists the steps from the door to the answer.
"""

from typing import Annotated, Any

from fastapi import APIRouter, Depends, File, Form, Header, Query, Request, UploadFile
from fastapi.responses import Response

from model.inference.choices import RefineMode
from service import pipeline
from service.answer import FILE_MEDIA_TYPES, Mesh, Options
from service.door import PATH, Context
from service.errors import ErrorCode, error_body
from service.schemas import ErrorResponse, ReconstructResponse
from service.state import get_state, require_api_key

router = APIRouter()

# Per error status: what it means, and an example of its body (its `code` is one of the
# ErrorCode enum the schema lists; docs/service.md's table says when each is sent).
_ERROR_EXAMPLES: dict[int, tuple[str, ErrorCode, str, str | None]] = {
    400: ("malformed multipart, invalid JSON or a corrupt image",
          "corrupt_image", "the JPEG image could not be decoded: image file is truncated",
          "images[0]"),
    401: ("API keys are configured and none was sent", "unauthorized",
          "send a valid API key as 'Authorization: Bearer <key>'", "Authorization"),
    406: ("Accept: model/gltf-binary or model/obj together with ?mesh=none",
          "conflicting_options", "Accept: model/gltf-binary asks for the mesh and ?mesh=none "
          "leaves it out; drop one of them", "mesh"),
    413: ("a file, the request, an image's pixels or the boxes field is too large",
          "file_too_large", "the file is larger than 10485760 bytes", "images[1]"),
    415: ("a file that is not JPEG, PNG or WebP (judged from its bytes)",
          "unsupported_image_type", "not a JPEG, PNG or WebP image (judged from its bytes)",
          "images[0]"),
    422: ("no views, too many views, an image or box too small, or a bad box",
          "box_outside_image", "box [700, 10, 900, 300] does not overlap the 640x480 image",
          "boxes[0]"),
    429: ("the service is at capacity (requests, views or bytes in flight, or the queue); "
          "retry after Retry-After seconds", "too_busy",
          "the service is at capacity (views in flight); retry after 1 s", None),
    500: ("the batch this request ran in failed, or an unexpected error (logged with the "
          "request id of the X-Request-ID header)", "internal_error",
          "the service failed on this request (request id 3f2a...); it has been logged, and "
          "the service keeps running", None),
    503: ("the model is still loading", "not_ready",
          "the model is still loading; retry shortly", None),
    504: ("the request's deadline (from its first byte) passed before it was answered",
          "deadline_exceeded", "the request's deadline of 60 s passed in the queue", None),
}
_ERRORS: dict[int | str, dict[str, Any]] = {
    status: {"model": ErrorResponse, "description": text,
             "content": {"application/json": {"example": error_body(code, message, field)}}}
    for status, (text, code, message, field) in _ERROR_EXAMPLES.items()
}
_ERRORS[200] = {
    "description": "the reconstruction as JSON; with `Accept: model/gltf-binary` the rigged GLB "
                   "itself, `application/x-npz` the SMPL parameters, `model/obj` the body mesh",
    "content": {media_type: {"schema": {"type": "string", "format": "binary"}}
                for media_type in FILE_MEDIA_TYPES.values()},
}


Images = Annotated[list[UploadFile], File(
    description="the views of one person: JPEG, PNG or WebP (sniffed from the bytes)")]
Boxes = Annotated[str | None, Form(
    # The format lives in the description: Swagger UI pre-fills the first example (or "string"
    # without one), and anything there but "" fails a one-image "Try it out" (a two-entry
    # example: boxes_wrong_count).
    description="optional; leave empty to detect the person in every view. A JSON array with "
                "one entry per image, in upload order: [x1, y1, x2, y2] in pixels of the image "
                "as decoded with its EXIF orientation applied, or null to detect in that view; "
                "e.g. [[250, 60, 390, 440], null] for two images",
    examples=[""])]
MeshQuery = Annotated[Mesh, Query(
    description="glb: include the mesh as base64 GLB; none: parameters only")]
RefineQuery = Annotated[RefineMode | None, Query(
    description="keypoints: fit the shared body and each view's camera to the views' BlazePose "
                "keypoints after the network (the response then carries the network's own "
                "estimate and a refinement block); none: the network alone. Default: "
                "UHMR_REFINE")]
KeypointsQuery = Annotated[bool, Query(
    description="also run the keypoint model inside given boxes (views without a box get "
                "keypoints whenever UHMR_DETECTOR=blazepose); about 50 ms a view")]
AcceptHeader = Annotated[str | None, Header(
    description="model/gltf-binary: the rigged GLB file itself; application/x-npz: the SMPL "
                "parameters (numpy .npz); model/obj: the body mesh; else the JSON")]


@router.post(PATH, response_model=ReconstructResponse, responses=_ERRORS,
             operation_id="reconstruct",
             dependencies=[Depends(require_api_key)], tags=["reconstruct"],
             summary="Reconstruct one person from 1..UHMR_MAX_VIEWS views")
async def reconstruct(request: Request, context: Context, images: Images, boxes: Boxes = None,
                      mesh: MeshQuery = "glb", refine: RefineQuery = None,
                      keypoints: KeypointsQuery = False, accept: AcceptHeader = None) -> Response:
    """One shared body (betas, pose), per-view cameras, 2D/3D joints and a GLB mesh.

    Requests arriving together are batched into one forward pass (see /info).
    """
    options = Options(boxes=boxes, mesh=mesh, refine=refine, keypoints=keypoints,
                               accept=accept)
    return await pipeline.run(get_state(request), context, images, options)
