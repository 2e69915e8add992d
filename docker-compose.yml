# ITERS Studio, local multi-container deployment:
#   cp .env.example .env   # then set the secrets in .env
#   docker-compose up -d --build
#   docker-compose up -d --scale worker=3      # more training workers
# UI and API on http://localhost:${ITERS_UI_PORT:-8080}/ (nginx proxies /api to the api service).
# Secrets have no defaults: compose refuses to start until POSTGRES_PASSWORD and ITERS_SECRET_KEY are set,
# and the API/worker refuse to start in the compose deployment without them (iters.settings).

x-iters-env: &iters-env
  ITERS_DEPLOYMENT: compose
  ITERS_SECRET_KEY: ${ITERS_SECRET_KEY:?set ITERS_SECRET_KEY in .env (at least 16 characters)}
  ITERS_DATABASE_URL: postgresql+psycopg://${POSTGRES_USER:-iters}:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env}@postgres:5432/${POSTGRES_DB:-iters}
  ITERS_BROKER_URL: redis://redis:6379/0
  ITERS_ARTIFACTS_DIR: /var/lib/iters/artifacts
  ITERS_VISIBILITY_TIMEOUT_S: ${ITERS_VISIBILITY_TIMEOUT_S:-21600}
  ITERS_MAX_BODY_BYTES: ${ITERS_MAX_BODY_BYTES:-1000000}

services:
  postgres:
    image: postgres:16-alpine
    restart: unless-stopped
    environment:
      POSTGRES_USER: ${POSTGRES_USER:-iters}
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env}
      POSTGRES_DB: ${POSTGRES_DB:-iters}
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U $${POSTGRES_USER} -d $${POSTGRES_DB}"]
      interval: 5s
      timeout: 5s
      retries: 20

  redis:
    image: redis:7-alpine
    restart: unless-stopped
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redisdata:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 20

  api:
    build:
      context: .
      dockerfile: docker/api.Dockerfile
    image: iters-studio/api:latest
    restart: unless-stopped
    environment:
      <<: *iters-env
      ITERS_HOST: 0.0.0.0
      ITERS_PORT: "8000"
      ITERS_AUTH_REQUIRED: "true"
      ITERS_CORS_ORIGINS: ${ITERS_CORS_ORIGINS:-[]}
      # API processes (uvicorn workers): ITERS_API_WORKERS; unset = one per CPU of the container, at most 4 (PostgreSQL)
      # ITERS_API_WORKERS: "2"
    command: ["iters", "serve"]        # migrates the database first
    volumes:
      - artifacts:/var/lib/iters/artifacts
    depends_on:
      postgres:
        condition: service_healthy
      redis:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request,sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/api/v1/envs', timeout=4).status == 200 else 1)"]
      interval: 15s
      timeout: 5s
      start_period: 30s
      retries: 5
    expose:
      - "8000"

  worker:
    build:
      context: .
      dockerfile: docker/worker.Dockerfile
    image: iters-studio/worker:latest
    restart: unless-stopped
    environment:
      <<: *iters-env
      ITERS_AUTH_REQUIRED: "true"
    # No container_name and no published ports, so `--scale worker=N` works. One task per container.
    command: ["celery", "-A", "iters_worker.app", "worker", "--loglevel=INFO", "--concurrency=1", "-Q", "training"]
    volumes:
      - artifacts:/var/lib/iters/artifacts   # shared checkpoints, R_s and buffers (every worker + the API)
    depends_on:
      api:
        condition: service_healthy           # the API has migrated the schema
      redis:
        condition: service_healthy
    healthcheck:
      test: ["CMD-SHELL", "celery -A iters_worker.app inspect ping --timeout 10 -d celery@$$HOSTNAME >/dev/null"]
      interval: 60s
      timeout: 20s
      start_period: 60s
      retries: 3
    stop_grace_period: 60s                   # warm shutdown; an unfinished chunk resumes from its checkpoint

  ui:
    build:
      context: .
      dockerfile: docker/ui.Dockerfile
    image: iters-studio/ui:latest
    restart: unless-stopped
    ports:
      - "${ITERS_UI_BIND:-127.0.0.1}:${ITERS_UI_PORT:-8080}:80"
    depends_on:
      api:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1/"]
      interval: 15s
      timeout: 5s
      retries: 5

volumes:
  pgdata:
  redisdata:
  artifacts:
