# TopoField service image: the steps of `make setup` (CPU torch first, pinned by
# constraints.txt; the clients; the package), then `topofield serve` on 0.0.0.0:8000 with the
# scene store on a volume.
#
# The image listens on every interface, so mutating routes must not be open by accident: give
# the service an API token (RFC 6750 bearer), or it refuses to start. Opening them without a
# token takes the explicit TOPOFIELD_ALLOW_OPEN_MUTATIONS=true (a trusted network only).
#
#   docker build -t topofield .                       # add --build-arg DEMO=1 to bake the demo scene
#   docker run -p 8000:8000 -e TOPOFIELD_API_TOKEN=<16+ chars, e.g. secrets.token_urlsafe(32)> -v topofield-store:/data/store topofield
#   docker run ... -p 7447:7447 -e TOPOFIELD_ZENOH_ENABLED=true -e TOPOFIELD_ZENOH_LISTEN=tcp/0.0.0.0:7447 \
#     -e TOPOFIELD_ZENOH_USERS_FILE=/data/zenoh-users.txt topofield   # beyond loopback: zenoh auth
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_CONSTRAINT=/app/constraints.txt \
    HF_HUB_OFFLINE=1 \
    TRANSFORMERS_OFFLINE=1 \
    TOKENIZERS_PARALLELISM=false \
    OMP_WAIT_POLICY=PASSIVE \
    TOPOFIELD_STORE_PATH=/data/store \
    TOPOFIELD_HOST=0.0.0.0 \
    TOPOFIELD_PORT=8000

WORKDIR /app

# torch first, the CPU wheel of the version constraints.txt pins (every pip below keeps it:
# PIP_CONSTRAINT): a bare `torch` would pull a multi-GB CUDA build
COPY constraints.txt ./
RUN pip install torch --index-url https://download.pytorch.org/whl/cpu

# The dependencies before the sources, so that a code change reinstalls only the packages: the
# dependency lists of the core (pyproject.toml) and of the service (service/pyproject.toml), and
# the clients (./clients, the topofield-client distribution: on no index, so named by folder).
COPY pyproject.toml README.md ./
COPY service/pyproject.toml ./service/
COPY clients ./clients
RUN python -c "import tomllib; d = [r for f in ('pyproject.toml', 'service/pyproject.toml') for r in tomllib.load(open(f, 'rb'))['project']['dependencies'] if not r.startswith(('topofield==', 'topofield-client=='))]; print('\n'.join(d))" > /tmp/requirements.txt \
    && pip install ./clients -r /tmp/requirements.txt \
    && rm /tmp/requirements.txt

# three distributions: the core (.), the service (./service); the clients are installed above
COPY topofield ./topofield
COPY service ./service
RUN pip install --no-deps . ./service && pip check && topofield --help > /dev/null

RUN useradd --create-home --uid 10001 topofield \
    && mkdir -p /data/store \
    && chown -R topofield:topofield /data
USER topofield

# DEMO=1: generate and build the demo apartment into the store at build time (minutes)
ARG DEMO=0
RUN if [ "$DEMO" = "1" ]; then topofield demo --no-serve; fi

VOLUME ["/data/store"]
EXPOSE 8000 7447
# /healthz on the port the service was given (TOPOFIELD_PORT), on loopback unless it was bound
# to one address
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s \
    CMD python -c "import os, urllib.request as u; h = os.environ.get('TOPOFIELD_HOST', '0.0.0.0'); h = {'0.0.0.0': '127.0.0.1', '': '127.0.0.1', '::': '[::1]'}.get(h, '[%s]' % h if ':' in h else h); u.urlopen('http://%s:%s/healthz' % (h, os.environ.get('TOPOFIELD_PORT', '8000')), timeout=3)"

CMD ["topofield", "serve"]
