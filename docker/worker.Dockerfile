# syntax=docker/dockerfile:1
# The worker image: the backend with its `train` extra (torch CPU, stable-baselines3, highway-env) + the
# Celery worker. torch comes from PyTorch's CPU wheel index (no CUDA libraries: ~200 MB instead of GBs).
FROM python:3.11-slim AS base
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VIRTUAL_ENV=/opt/venv PATH=/opt/venv/bin:$PATH
RUN python -m venv /opt/venv && useradd --create-home --uid 10001 iters
WORKDIR /app

# 1. torch (CPU build) alone: the largest layer, changes only with the pin.
COPY requirements/constraints.txt requirements/constraints.txt
RUN pip install --index-url "$TORCH_INDEX_URL" "torch==$(sed -n 's/^torch==//p' requirements/constraints.txt)"

# 2. The other dependencies of the backend (with `train`) and of the worker.
COPY backend/pyproject.toml backend/pyproject.toml
COPY worker/pyproject.toml worker/pyproject.toml
RUN python -c "import tomllib; p=tomllib.load(open('backend/pyproject.toml','rb'))['project']; w=tomllib.load(open('worker/pyproject.toml','rb'))['project']; print('\n'.join(p['dependencies']+p['optional-dependencies']['train']+[d for d in w['dependencies'] if not d.startswith('iters')]))" > /tmp/deps.txt \
 && pip install -c requirements/constraints.txt -r /tmp/deps.txt

# 3. The code.
COPY backend/src backend/src
COPY worker/src worker/src
RUN pip install --no-deps -e backend -e worker && python -c "import iters_worker.app" \
 && mkdir -p /var/lib/iters/artifacts && chown -R iters /var/lib/iters

USER iters
ENV ITERS_ARTIFACTS_DIR=/var/lib/iters/artifacts
HEALTHCHECK --interval=60s --timeout=20s --start-period=60s --retries=3 \
  CMD celery -A iters_worker.app inspect ping --timeout 10 -d "celery@$HOSTNAME" >/dev/null || exit 1
# One training task at a time per container; scale out with `docker-compose up --scale worker=N`.
CMD ["celery", "-A", "iters_worker.app", "worker", "--loglevel=INFO", "--concurrency=1", "-Q", "training"]
