# TrackScope service image: the web app (`trackscope serve`) and the workers (`trackscope worker`).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    TRACKSCOPE_DATA_DIR=/data

WORKDIR /app
# Dependencies first (better layer caching), then the code.
COPY pyproject.toml README.md ./
COPY backend ./backend
COPY migrations ./migrations
COPY frontend ./frontend
COPY sample_runs ./sample_runs
RUN pip install -e . \
 && useradd --system --uid 1000 --home /app trackscope \
 && mkdir -p /data && chown trackscope /data

USER trackscope
VOLUME ["/data"]
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s \
  CMD python -c "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/api/v1/health').status != 200)"
CMD ["trackscope", "serve", "--host", "0.0.0.0", "--port", "8000", "--no-worker", "--no-demo"]
