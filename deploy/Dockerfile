# The one project image every service of docker-compose.yml runs from (`python -m services.<name>`, `sesa ...`).
#   docker build -f deploy/Dockerfile -t sesa-sac:0.1.0 .     (or `docker compose build`)
# Behind a TLS-intercepting proxy, hand pip the CA bundle as a build secret (never baked into a layer):
#   docker build --secret id=ca,src=/etc/ssl/certs/ca-certificates.crt ...
# BASE: CPython 3.11 on Debian bookworm. The default is the tag's multi-arch index, pinned by digest so a
# rebuild gets the same base (refresh: `docker buildx imagetools inspect python:3.11.7-slim-bookworm`).
# `make image-test` builds one locally (no registry there) and passes it here.
# The CUDA image (docs/deploy/gpu.md): the same build with PyTorch's CUDA 12.8 wheels,
#   docker build -f deploy/Dockerfile --build-arg TORCH_VARIANT=cu128 -t sesa-sac:0.1.0-cuda .
ARG BASE=python:3.11.7-slim-bookworm@sha256:53d6284a40eae6b625f22870f5faba6c54f2a28db9027408f4dee111f1e885a2
FROM ${BASE}
# TORCH_VARIANT: which torch build, as PyTorch's wheel index and local version label name it (cpu, the
# default; cu128 for CUDA 12.8). TORCH_INDEX: where it comes from (PyTorch's index of that variant, a mirror,
# or `make image-test`'s local one).
ARG TORCH_VARIANT=cpu
ARG TORCH_INDEX=https://download.pytorch.org/whl/${TORCH_VARIANT}

# rsync: `ray up deploy/ray/cluster.yaml` syncs files into the container. No GL or GUI libraries: the
# renderer is PyBullet's TinyRenderer (CPU, headless) and OpenCV is the headless build. Its version is not
# pinned: bookworm's security updates replace a pinned one, and the build would fail (hadolint's DL3008).
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends rsync \
    && rm -rf /var/lib/apt/lists/*

# The mount points of docker-compose.yml's volumes, owned by the user (a new named volume takes the
# ownership of the folder it is mounted on).
RUN useradd --create-home --uid 10001 sesa \
    && mkdir -p /data /runs /checkpoints /snapshots && chown sesa:sesa /data /runs /checkpoints /snapshots
WORKDIR /app

# The pinned dependencies, from pyproject.toml alone, in a layer of their own: a code edit reuses it.
# torch first, pyproject's pin as PyTorch's TORCH_VARIANT build (PyPI's default wheel is the multi-GB CUDA
# build; the default here is the CPU one; torch's own dependencies, CUDA's libraries included, from PyPI).
COPY pyproject.toml ./
RUN --mount=type=secret,id=ca \
    if [ -s /run/secrets/ca ]; then export PIP_CERT=/run/secrets/ca; fi \
    && python -c "import tomllib; print(*tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies'], sep='\n')" \
       > /tmp/requirements.txt \
    && pip install --no-cache-dir --extra-index-url "${TORCH_INDEX}" "$(grep '^torch==' /tmp/requirements.txt)+${TORCH_VARIANT}" \
    && pip install --no-cache-dir -r /tmp/requirements.txt \
    && rm /tmp/requirements.txt

# The project itself, editable as in development: presets are read from /app/deploy/configs.
COPY README.md ./
COPY common ./common
COPY services ./services
COPY deploy/configs ./deploy/configs
RUN --mount=type=secret,id=ca \
    if [ -s /run/secrets/ca ]; then export PIP_CERT=/run/secrets/ca; fi \
    && pip install --no-cache-dir --no-deps -e .

USER 10001
ENV PYTHONUNBUFFERED=1
