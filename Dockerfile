# TrackScope service image: the web app (`trackscope serve`) and the workers (`trackscope worker`).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    TRACKSCOPE_DATA_DIR=/data \
    TRACKSCOPE_CONFIG="" \
    NUMBA_CACHE_DIR=/data/cache/numba

WORKDIR /src
# Layer caching: the dependencies are installed in a layer of their own, from the packaging files alone
# (pyproject.toml, setup.py, constraints.txt) and empty stand-ins of the package folders, so a code change
# rebuilds only the layer below, which installs TrackScope itself (non-editable, --no-deps).
COPY pyproject.toml setup.py README.md constraints.txt ./
RUN mkdir -p backend/trackscope frontend migrations sample_runs \
 && touch backend/trackscope/__init__.py frontend/__init__.py migrations/__init__.py sample_runs/__init__.py \
 && pip install -c constraints.txt . \
 && pip uninstall -y trackscope \
 && rm -rf backend frontend migrations sample_runs
COPY backend ./backend
COPY frontend ./frontend
COPY migrations ./migrations
COPY sample_runs ./sample_runs
# Non-editable: the pages, migrations and demo data come from the installed package (importlib.resources).
RUN pip install --no-deps -c constraints.txt . \
 && rm -rf /src \
 && useradd --system --uid 1000 --home /data trackscope \
 && mkdir -p /data/cache/numba && chown -R trackscope /data

WORKDIR /data
USER trackscope
VOLUME ["/data"]
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s \
  CMD python -c "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/api/v1/health').status != 200)"
CMD ["trackscope", "serve", "--host", "0.0.0.0", "--port", "8000", "--no-worker", "--no-demo"]
