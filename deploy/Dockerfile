# One image for every FCP service and the `fcp` CLI. Build from the repository root:
#   docker build -f deploy/Dockerfile -t fcp:0.1.0 .
# (docker compose -f deploy/docker-compose.yml build does the same.)
# BASE_IMAGE: any Debian-based CPython 3.11 image with pip; without registry access,
# deploy/offline-images.sh makes one under this default name.
ARG BASE_IMAGE=python:3.11.11-slim-bookworm
FROM ${BASE_IMAGE}

ARG FCP_UID=1000
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    # One BLAS thread per service: the stages are small problems and share the car computer's cores.
    OPENBLAS_NUM_THREADS=1 \
    OMP_NUM_THREADS=1 \
    MPLBACKEND=Agg

WORKDIR /opt/fcp
# Dependencies first, pinned, in their own layer: a code change does not reinstall them.
COPY deploy/requirements.lock deploy/requirements.lock
# Where pip finds packages (a mirror, a proxy): passed on as build arguments when set, unset otherwise.
ARG PIP_INDEX_URL
ARG PIP_EXTRA_INDEX_URL
ARG PIP_TRUSTED_HOST
RUN pip install --no-deps -r deploy/requirements.lock
COPY pyproject.toml README.md ./
COPY common common
COPY services services
COPY nodekit nodekit
COPY simulation simulation
COPY remote remote
COPY composition composition
COPY launch launch
COPY tools tools
COPY cli cli
COPY bench bench
COPY scenarios scenarios
RUN pip install --no-deps . && pip check

RUN useradd --uid "${FCP_UID}" --create-home --shell /usr/sbin/nologin fcp \
    && mkdir -p /data && chown fcp:fcp /data
USER fcp
VOLUME ["/data"]
# Each compose service names its own command (`fcp service NAME ...`); alone, the image shows the CLI.
CMD ["fcp", "--help"]
