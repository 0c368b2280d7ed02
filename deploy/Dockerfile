# The one project image every service of docker-compose.yml runs from (`python -m services.<name>` / `sesa ...`).
FROM python:3.11.7-slim-bookworm

RUN apt-get update \
    && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/*

RUN useradd --create-home --uid 10001 sesa
WORKDIR /app
COPY pyproject.toml README.md ./
COPY common ./common
COPY services ./services
COPY deploy/configs ./deploy/configs
# Editable, as in development: presets are read from /app/deploy/configs.
# The mount points of docker-compose.yml's volumes, owned by the user (a new named volume
# takes the ownership of the folder it is mounted on).
# torch first from PyTorch's CPU index (the pin of pyproject.toml): PyPI's default wheel is the
# multi-GB CUDA build. A GPU learner image swaps this index for a CUDA one.
RUN pip install --no-cache-dir torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu \
    && pip install --no-cache-dir -e . \
    && mkdir -p /data /runs /checkpoints /snapshots && chown sesa:sesa /data /runs /checkpoints /snapshots
USER sesa
ENV PYTHONUNBUFFERED=1
