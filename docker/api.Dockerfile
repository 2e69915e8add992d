# syntax=docker/dockerfile:1
# The API image: FastAPI + SQLAlchemy + the Celery *client*. No torch (the backend without its `train` extra).
FROM python:3.11-slim AS base
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VIRTUAL_ENV=/opt/venv PATH=/opt/venv/bin:$PATH
RUN python -m venv /opt/venv && useradd --create-home --uid 10001 iters
WORKDIR /app

# 1. Dependencies only (this layer is reused while only the code changes).
COPY requirements/constraints.txt requirements/constraints.txt
COPY backend/pyproject.toml backend/pyproject.toml
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('backend/pyproject.toml','rb'))['project']['dependencies']))" > /tmp/deps.txt \
 && pip install -c requirements/constraints.txt -r /tmp/deps.txt

# 2. The code. Installed in place (-e) so Alembic's migrations folder ships with it.
COPY backend/src backend/src
RUN pip install --no-deps -e backend && python -c "import iters.api, iters.serve" \
 && mkdir -p /var/lib/iters/artifacts && chown -R iters /var/lib/iters

USER iters
ENV ITERS_HOST=0.0.0.0 ITERS_PORT=8000 ITERS_ARTIFACTS_DIR=/var/lib/iters/artifacts
EXPOSE 8000
HEALTHCHECK --interval=15s --timeout=5s --start-period=30s --retries=5 \
  CMD python -c "import urllib.request,sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/api/v1/envs', timeout=4).status == 200 else 1)"
# Migrates the database, then serves the API.
CMD ["iters", "serve"]
