# One image for every resight service; compose.yaml picks the module per container.
#   docker compose build        (context: the repository root)
FROM python:3.11-slim

# libusb for Open3D's import; libgl1 + libgomp1 for OpenCV / Open3D / numba; libegl1 + libegl-mesa0 +
# libgl1-mesa-dri for the simulator's GL cameras (headless EGL, Mesa's llvmpipe).
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends libusb-1.0-0 libgl1 libgomp1 \
    libegl1 libegl-mesa0 libgl1-mesa-dri \
 && rm -rf /var/lib/apt/lists/*

# The same uv as the Makefile, so `uv sync --frozen` reads the lock the same way.
RUN pip install --no-cache-dir "uv==0.13.15"

WORKDIR /app
ENV UV_LINK_MODE=copy \
    UV_COMPILE_BYTECODE=1 \
    UV_PROJECT_ENVIRONMENT=/app/.venv \
    PYTHONUNBUFFERED=1

# The workspace (members: libs/resight, services/*, dashboard) and its locked dependencies.
COPY pyproject.toml uv.lock ./
COPY libs libs
COPY services services
COPY dashboard dashboard
COPY proto proto
RUN uv sync --frozen --all-packages --no-dev

RUN useradd --system --uid 10001 --home-dir /app resight \
 && mkdir -p /run/resight /data \
 && chown resight /run/resight /data
USER resight

ENV PATH=/app/.venv/bin:$PATH \
    RESIGHT_BUS_MODE=client \
    RESIGHT_BUS_CONNECT=tcp/router:7447 \
    RESIGHT_RUN_DIR=/run/resight \
    RESIGHT_DATA_DIR=/data

# Services stop on SIGTERM (docker stop) within 5 s.
STOPSIGNAL SIGTERM
CMD ["resight", "status"]
