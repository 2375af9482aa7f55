# TrackScope for production: web app, scalable analysis workers, PostgreSQL, Redis (Huey queue).
#
#   docker compose up -d --build
#   docker compose up -d --scale worker=4          # more analysis workers
#   docker compose logs web | grep -A3 "First start"   # first admin password and API key (printed once)
#   docker compose exec web trackscope apikey create --name logger-12 --device phone-12
#
# The web app migrates the database at start; workers wait for it (depends_on) and migrate idempotently
# under an advisory lock. Raw uploads live in the shared `data` volume, which web and workers must both see
# (on several hosts use a shared file system for it). Put a TLS-terminating reverse proxy in front of `web`
# and set TRACKSCOPE_COOKIE_SECURE=true.
name: trackscope

x-trackscope-env: &trackscope-env
  TRACKSCOPE_DATA_DIR: /data
  TRACKSCOPE_DATABASE_URL: postgresql+psycopg://trackscope:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}@postgres:5432/trackscope
  TRACKSCOPE_QUEUE_URL: redis://redis:6379/0
  TRACKSCOPE_MAX_UPLOAD_MB: ${TRACKSCOPE_MAX_UPLOAD_MB:-500}
  TRACKSCOPE_NIGHTLY_CRON: ${TRACKSCOPE_NIGHTLY_CRON:-0 3 * * *}
  TRACKSCOPE_NIGHTLY_PARALLELISM: ${TRACKSCOPE_NIGHTLY_PARALLELISM:-2}
  TRACKSCOPE_COOKIE_SECURE: ${TRACKSCOPE_COOKIE_SECURE:-false}
  TZ: ${TZ:-UTC}

services:
  postgres:
    image: postgres:16
    restart: unless-stopped
    environment:
      POSTGRES_DB: trackscope
      POSTGRES_USER: trackscope
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U trackscope -d trackscope"]
      interval: 5s
      timeout: 5s
      retries: 20

  redis:
    image: redis:7
    restart: unless-stopped
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redisdata:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 5s
      retries: 20

  web:
    build: .
    image: trackscope:latest
    restart: unless-stopped
    command: ["trackscope", "serve", "--host", "0.0.0.0", "--port", "8000", "--no-worker", "--no-demo"]
    environment: *trackscope-env
    ports:
      - "${TRACKSCOPE_PORT:-8000}:8000"
    volumes:
      - data:/data
    depends_on:
      postgres:
        condition: service_healthy
      redis:
        condition: service_healthy

  worker:
    image: trackscope:latest
    restart: unless-stopped
    # One analysis per container; scale with `--scale worker=N`. Only the first replica need schedule the
    # nightly job, but every replica may: the job records its slot, so it runs once per night.
    command: ["trackscope", "worker", "--workers", "1"]
    environment: *trackscope-env
    volumes:
      - data:/data
    depends_on:
      web:
        condition: service_started
      postgres:
        condition: service_healthy
      redis:
        condition: service_healthy
    deploy:
      replicas: 2

volumes:
  pgdata:
  redisdata:
  data:
