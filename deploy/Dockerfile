# The one project image every service runs from (`python -m services.<name>` / `sesa ...`).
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
RUN pip install --no-cache-dir -e . \
    && mkdir -p /data /runs && chown sesa:sesa /data /runs
USER sesa
ENV PYTHONUNBUFFERED=1
