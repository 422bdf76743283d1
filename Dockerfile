# The scrapelab service: REST API, dashboard and job runner, with SQLite in the /data volume.
#
#   docker build -t scrapelab .
#   docker run -p 8000:8000 -p 9090:9090 -p 9876:9876 -v scrapelab-data:/data \
#       -e SCRAPELAB_API_TOKENS="operator:<secret>:alice,viewer:<secret>" scrapelab
#
# Listening beyond loopback (as a container must) needs API tokens: without them the service
# refuses to start and says so. PostgreSQL instead of SQLite: -e SCRAPELAB_DATABASE_URL=postgresql+psycopg://...
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    SCRAPELAB_DATA_DIR=/data \
    SCRAPELAB_WEB_DIR=/app/web \
    SCRAPELAB_HOST=0.0.0.0 \
    SCRAPELAB_PORT=8000

WORKDIR /app
# torch first, from PyTorch's CPU index: PyPI's Linux torch is a multi-GB CUDA build.
RUN pip install --index-url https://download.pytorch.org/whl/cpu "torch==2.13.0"
COPY pyproject.toml README.md ./
COPY scrapelab ./scrapelab
COPY workflows ./workflows
COPY server ./server
COPY web ./web
RUN pip install ".[postgres,franka]" \
    && useradd --create-home --uid 10001 scrapelab \
    && mkdir -p /data && chown scrapelab /data

USER scrapelab
VOLUME ["/data"]
# 8000 the API and dashboard; 9090 and 9876 Rerun's web viewer and gRPC proxy. A scraping run's
# viser view (live, or a replay) listens on a free port of its own: for those, run with
# --network host; recordings and the Rerun viewer need only the three ports here.
EXPOSE 8000 9090 9876
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s \
    CMD python -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=4)"
CMD ["scrapelab", "serve"]
