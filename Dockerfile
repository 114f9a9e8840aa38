# TopoField service image: the steps of `make setup` (CPU torch first, then the package), then
# `topofield serve` on 0.0.0.0:8000 with the scene store on a volume.
#
#   docker build -t topofield .                       # add --build-arg DEMO=1 to bake the demo scene
#   docker run -p 8000:8000 -p 7447:7447 -v topofield-store:/data/store topofield
#   docker run ... -e TOPOFIELD_ZENOH_ENABLED=true -e TOPOFIELD_ZENOH_LISTEN=tcp/0.0.0.0:7447 topofield
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    HF_HUB_OFFLINE=1 \
    TRANSFORMERS_OFFLINE=1 \
    TOKENIZERS_PARALLELISM=false \
    OMP_WAIT_POLICY=PASSIVE \
    TOPOFIELD_STORE_PATH=/data/store \
    TOPOFIELD_HOST=0.0.0.0 \
    TOPOFIELD_PORT=8000

WORKDIR /app

# torch first, the CPU wheel: a bare `torch` would pull a multi-GB CUDA build
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu

COPY pyproject.toml README.md* ./
COPY topofield ./topofield
COPY service ./service
COPY clients ./clients
RUN pip install . && topofield --help > /dev/null

RUN useradd --create-home --uid 10001 topofield \
    && mkdir -p /data/store \
    && chown -R topofield:topofield /data
USER topofield

# DEMO=1: generate and build the demo apartment into the store at build time (minutes)
ARG DEMO=0
RUN if [ "$DEMO" = "1" ]; then topofield demo --no-serve; fi

VOLUME ["/data/store"]
EXPOSE 8000 7447
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s \
    CMD python -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=3)"

CMD ["topofield", "serve"]
