# resight's images, one per service, each holding only what its service imports (a multi-stage build).
#   docker compose build            (context: the repository root; compose.yaml names each service's target)
#   docker build -f deploy/Dockerfile --target drone_link -t resight-drone_link .
# Stages: `builder` (uv and the locked workspace) → one `venv-<service>` per service (`uv sync --package`:
# that service, the shared library and their locked dependencies, installed as wheels, not editable) →
# `runtime` (the base, the non-root user, the settings every service shares) → one image per service: the
# runtime plus its own venv and, for the simulator alone, the system libraries of its GL cameras and Open3D.
# The base is Debian bookworm (python:3.11-slim-bookworm) so that the pinned apt versions below exist.
# RUNTIME_IMAGE: the services' base, by default the same image; one with the same interpreter and no
# pip, venv or setuptools where there is one (make compose-test's stand-in, deploy/stand-in/base.sh
# runtime: its python3 is the build image's /usr/bin/python3, which the venvs' interpreter links to).
ARG PYTHON_IMAGE=python:3.11-slim-bookworm
ARG RUNTIME_IMAGE=${PYTHON_IMAGE}

# ---------------------------------------------------------------------------------------------------------
FROM ${PYTHON_IMAGE} AS builder
SHELL ["/bin/bash", "-o", "pipefail", "-c"]
# Extra CA certificates (deploy/ca/*.crt; none in the repository): where PyPI is reached through a
# TLS-inspecting proxy, `make compose-test` copies the host's there so that the build's pip and uv reach
# the registry as the host does. Only this stage has them; no image a service runs carries them.
COPY deploy/ca/ /usr/local/share/ca-certificates/
RUN update-ca-certificates >/dev/null
# binutils: slim-venv's strip (no image a service runs carries it)
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends binutils=2.40-2 \
 && rm -rf /var/lib/apt/lists/* /var/cache/apt/*
ENV SSL_CERT_FILE=/etc/ssl/certs/ca-certificates.crt \
    PIP_CERT=/etc/ssl/certs/ca-certificates.crt \
    UV_SYSTEM_CERTS=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
# The same uv as the Makefile, so `uv sync --frozen` reads the lock the same way.
RUN python3 -m venv /opt/uv && /opt/uv/bin/pip install --no-cache-dir "uv==0.13.15"
ENV PATH=/opt/uv/bin:$PATH \
    UV_LINK_MODE=copy \
    UV_COMPILE_BYTECODE=1 \
    UV_PYTHON=python3 \
    UV_PYTHON_DOWNLOADS=never \
    UV_PROJECT_ENVIRONMENT=/app/.venv
WORKDIR /src
# The workspace (members: libs/resight, services/*, dashboard, evals) and its lock; evals is never installed.
COPY pyproject.toml uv.lock ./
COPY libs libs
COPY services services
COPY dashboard dashboard
COPY evals/pyproject.toml evals/pyproject.toml
# what no running service loads (tests, stubs, Open3D's GUI and ML parts, Dash's JavaScript) and the
# symbol tables of the extension modules that ship them, taken out of each venv before it is copied
COPY deploy/slim-venv.sh /usr/local/bin/slim-venv

# ---------------------------------------------------------------------------------------------------------
# One venv per service: `uv sync --package` installs that service, the shared library with the extras the
# service asks for (resight[render]: numba, [video]: PyAV, [image]: OpenCV — libs/resight/pyproject.toml) and
# their locked dependencies, nothing else; `--no-install-package` leaves out what a dependency declares but
# the service never loads (checked against the code).
# the simulator: Open3D without its Jupyter widgets (ipywidgets, IPython and what they pull in; Open3D's
# import and its ray caster never load them; its plotly/dash drawing is imported at start, so it stays)
FROM builder AS venv-sim
RUN --mount=type=cache,target=/root/.cache/uv uv sync --frozen --no-dev --no-editable --package resight-sim \
    --no-install-package ipywidgets --no-install-package widgetsnbextension --no-install-package jupyterlab-widgets \
    --no-install-package ipython --no-install-package ipython-pygments-lexers --no-install-package jedi \
    --no-install-package parso --no-install-package matplotlib-inline --no-install-package pexpect \
    --no-install-package ptyprocess --no-install-package prompt-toolkit --no-install-package wcwidth \
    --no-install-package stack-data --no-install-package executing --no-install-package asttokens \
    --no-install-package pure-eval --no-install-package comm --no-install-package traitlets \
    --no-install-package jupyter-core --no-install-package nbformat --no-install-package fastjsonschema \
    --no-install-package jsonschema --no-install-package jsonschema-specifications \
    --no-install-package referencing --no-install-package rpds-py --no-install-package pygments \
    --no-install-package configargparse \
 && slim-venv /app/.venv

FROM builder AS venv-rover_sensing
RUN --mount=type=cache,target=/root/.cache/uv uv sync --frozen --no-dev --no-editable --package resight-rover-sensing \
 && slim-venv /app/.venv

FROM builder AS venv-map_store
RUN --mount=type=cache,target=/root/.cache/uv uv sync --frozen --no-dev --no-editable --package resight-map-store \
 && slim-venv /app/.venv

FROM builder AS venv-renderer
RUN --mount=type=cache,target=/root/.cache/uv uv sync --frozen --no-dev --no-editable --package resight-renderer \
 && slim-venv /app/.venv

FROM builder AS venv-drone_link
RUN --mount=type=cache,target=/root/.cache/uv uv sync --frozen --no-dev --no-editable --package resight-drone-link \
 && slim-venv /app/.venv

# the tracker: filterpy's Kalman filter needs scipy, not the matplotlib it declares for its plots
FROM builder AS venv-tracker
RUN --mount=type=cache,target=/root/.cache/uv uv sync --frozen --no-dev --no-editable --package resight-tracker \
    --no-install-package matplotlib --no-install-package pillow --no-install-package fonttools \
    --no-install-package kiwisolver --no-install-package contourpy --no-install-package cycler \
    --no-install-package pyparsing --no-install-package python-dateutil \
 && slim-venv /app/.venv

# mission: its own service and `resight mission run` (the command the stack's test runs inside it)
FROM builder AS venv-mission
RUN --mount=type=cache,target=/root/.cache/uv uv sync --frozen --no-dev --no-editable --package resight-mission \
 && slim-venv /app/.venv

FROM builder AS venv-dashboard
RUN --mount=type=cache,target=/root/.cache/uv uv sync --frozen --no-dev --no-editable --package resight-dashboard \
 && slim-venv /app/.venv

# the Foxglove bridge passes video on as the drone sent it: no decoder, no renderer
FROM builder AS venv-foxglove_bridge
RUN --mount=type=cache,target=/root/.cache/uv uv sync --frozen --no-dev --no-editable --package resight-foxglove-bridge \
 && slim-venv /app/.venv

# ---------------------------------------------------------------------------------------------------------
FROM ${RUNTIME_IMAGE} AS runtime
# a numeric user (hadolint DL3066: a name cannot be checked for being non-root)
RUN useradd --uid 10001 --gid 0 --home-dir /app --no-create-home --shell /usr/sbin/nologin resight \
 && mkdir -p /app /run/resight /data /var/cache/resight/numba \
 && chown -R 10001:0 /run/resight /data /var/cache/resight
WORKDIR /app
# NUMBA_CACHE_DIR: numba caches its compiled kernels beside their module by default, which the non-root
# user cannot write in site-packages ("cannot cache function ...: no locator available"); XDG_CACHE_HOME:
# Mesa's shader cache (the simulator's GL cameras), which would go to the home folder.
ENV PATH=/app/.venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    XDG_CACHE_HOME=/var/cache/resight \
    NUMBA_CACHE_DIR=/var/cache/resight/numba \
    RESIGHT_BUS_MODE=client \
    RESIGHT_BUS_CONNECT=tcp/127.0.0.1:7447 \
    RESIGHT_RUN_DIR=/run/resight \
    RESIGHT_DATA_DIR=/data
# Services stop on SIGTERM (docker stop) within 5 s.
STOPSIGNAL SIGTERM

# numba's parallel kernels (resight.render, the simulator's) run on OpenMP: libgomp ("No threading layer
# could be loaded" without it)
FROM runtime AS runtime-numba
SHELL ["/bin/bash", "-o", "pipefail", "-c"]
USER 0
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends libgomp1=12.2.0-14+deb12u1 \
 && rm -rf /var/lib/apt/lists/* /var/cache/apt/*
USER 10001

# ---------------------------------------------------------------------------------------------------------
FROM runtime-numba AS sim
USER 0
# libegl1 + libegl-mesa0 + libgl1-mesa-dri: headless EGL and Mesa's llvmpipe for the GL cameras (moderngl);
# libgl1 + libegl1 + libusb-1.0-0: what Open3D 0.20 loads (ImportError libEGL.so.1 without it).
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
    libegl1=1.6.0-1 libgl1=1.6.0-1 libegl-mesa0=22.3.6-1+deb12u2 libgl1-mesa-dri=22.3.6-1+deb12u2 \
    libusb-1.0-0=2:1.0.26-1 \
 && rm -rf /var/lib/apt/lists/* /var/cache/apt/*
COPY --from=venv-sim /app/.venv /app/.venv
USER 10001
CMD ["python", "-m", "resight_sim"]

FROM runtime-numba AS rover_sensing
COPY --from=venv-rover_sensing /app/.venv /app/.venv
USER 10001
CMD ["python", "-m", "resight_rover_sensing"]

FROM runtime-numba AS map_store
COPY --from=venv-map_store /app/.venv /app/.venv
USER 10001
CMD ["python", "-m", "resight_map_store"]

FROM runtime-numba AS renderer
COPY --from=venv-renderer /app/.venv /app/.venv
USER 10001
CMD ["python", "-m", "resight_renderer"]

FROM runtime AS drone_link
COPY --from=venv-drone_link /app/.venv /app/.venv
USER 10001
CMD ["python", "-m", "resight_drone_link"]

FROM runtime-numba AS tracker
COPY --from=venv-tracker /app/.venv /app/.venv
USER 10001
CMD ["python", "-m", "resight_tracker"]

FROM runtime-numba AS mission
COPY --from=venv-mission /app/.venv /app/.venv
USER 10001
CMD ["python", "-m", "resight_mission"]

FROM runtime AS dashboard
COPY --from=venv-dashboard /app/.venv /app/.venv
USER 10001
CMD ["python", "-m", "resight_dashboard"]

FROM runtime AS foxglove_bridge
COPY --from=venv-foxglove_bridge /app/.venv /app/.venv
USER 10001
CMD ["python", "-m", "resight_foxglove_bridge"]
