# U-HMR service image. Build from the repository root:
#   docker build -f docker/Dockerfile -t uhmr-service:cpu .
# CUDA hosts: the same file with PyTorch's CUDA wheels (they bundle the CUDA runtime, cuDNN and
# cuBLAS; the host needs only the NVIDIA driver and the container toolkit):
#   docker build -f docker/Dockerfile -t uhmr-service:cuda \
#     --build-arg TORCH_INDEX_URL=https://download.pytorch.org/whl/cu128 \
#     --build-arg TORCH_VERSION=2.13.0+cu128 .
# See docs/deployment.md for run commands, mounts and compose profiles.

# Any Debian-based Python 3.11 image with python/pip on PATH.
ARG PYTHON_IMAGE=python:3.11-slim-bookworm

# ---------------------------------------------------------------------------------------------
# builder: a virtualenv at /opt/venv with torch and the project; copied whole into the runtime.
FROM ${PYTHON_IMAGE} AS builder

# torch comes from PyTorch's own index: its CPU build is about a tenth of the default
# CUDA wheel from PyPI. TORCH_FIND_LINKS adds a folder of local wheels (offline builds).
ARG TORCH_VERSION=2.13.0+cpu
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ARG TORCH_FIND_LINKS=""

ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/venv/bin:$PATH

# torch alone first: the largest layer, rebuilt only when the torch arguments change.
RUN python -m venv /opt/venv \
    && PIP_FIND_LINKS="$TORCH_FIND_LINKS" pip install --index-url "$TORCH_INDEX_URL" "torch==${TORCH_VERSION}"

# The runtime dependencies, read from pyproject.toml (no dev extras), in their own layer so a
# source or README change does not re-download them. torch is already satisfied.
WORKDIR /src
COPY pyproject.toml ./
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" \
        >/tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt

# The project itself (non-editable, with model/body/assets and model/assets as package data).
COPY README.md ./
COPY model ./model
COPY service ./service
# torch's C++ headers and C++ test binaries (~150 MB) serve only extension builds and torch's
# own test suite; the runtime image has no compiler for either.
RUN pip install --no-deps . \
    && python -c "import model, service; print('installed', model.__file__)" \
    && rm -rf /opt/venv/lib/python3*/site-packages/torch/include \
              /opt/venv/lib/python3*/site-packages/torch/test

# ---------------------------------------------------------------------------------------------
# runtime: the same base, the venv, a non-root user; no compilers, no pip cache, no sources.
FROM ${PYTHON_IMAGE} AS runtime

# Mesa's EGL (llvmpipe) is needed only to render pictures in the container (model.data.render,
# moderngl on EGL: `uhmr synth`, overlays); POST /reconstruct never renders, so the default
# image leaves it out (about 350 MB). glcontext opens the unversioned libGL.so / libEGL.so,
# which Debian ships only in -dev packages, hence the two links.
ARG WITH_EGL=false
# DL3008: the Debian release is pinned by the base image tag; pinning exact package versions
# would break the build at every Debian point release.
# hadolint ignore=DL3008
RUN if [ "$WITH_EGL" = "true" ]; then \
        apt-get update \
        && apt-get install -y --no-install-recommends libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri \
        && rm -rf /var/lib/apt/lists/* \
        && for lib in libGL libEGL; do \
               so="$(find /usr/lib -name "$lib.so.1" -print -quit)" && ln -sf "$so" "${so%.1}"; \
           done; \
    fi \
    && groupadd --system --gid 10001 uhmr \
    && useradd --system --uid 10001 --gid uhmr --create-home --home-dir /home/uhmr uhmr \
    && mkdir -p /models

COPY --from=builder /opt/venv /opt/venv
COPY docker/entrypoint.sh /usr/local/bin/uhmr-entrypoint

ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    HOME=/home/uhmr

WORKDIR /home/uhmr
USER 10001:10001
EXPOSE 8000

# /ready answers 200 only once the model is loaded and warmed up; urlopen raises (exit 1) on
# 503 or a refused connection. start-period covers model load + warm-up (see docker-compose.yml).
HEALTHCHECK --interval=10s --timeout=5s --start-period=120s --retries=3 \
    CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/ready', timeout=4)"]

ENTRYPOINT ["/usr/local/bin/uhmr-entrypoint"]
# One process: the dynamic batcher's queue lives in one process, so scale out by replicas
# (docker-compose.yml profile "scale"), never by --workers. service.supervise starts the server
# again should it die (a native crash); compose's restart policy covers the supervisor itself.
CMD ["python", "-m", "service.supervise", "uvicorn", "service.app:create_app", "--factory", "--host", "0.0.0.0", "--port", "8000", "--workers", "1"]
