# Stand-in for eclipse/zenoh:<version> where the official image cannot be pulled: a Zenoh router from the
# locked eclipse-zenoh package (the same version as the services' bus), taking zenohd's flags and answering
# the REST admin query the healthcheck asks. Context: deploy/ (deploy/stand-in/images.sh builds it).
ARG PYTHON_IMAGE=python:3.11-slim-bookworm
FROM ${PYTHON_IMAGE}
ARG ZENOH_VERSION=1.10.2
SHELL ["/bin/bash", "-o", "pipefail", "-c"]
# wget: what compose.yaml's healthcheck runs (the official image has busybox's)
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends wget=1.21.3-1+deb12u1 \
 && rm -rf /var/lib/apt/lists/* /var/cache/apt/*
# Extra CA certificates for this build's pip only (deploy/ca/README.md); removed again.
COPY ca/ /tmp/ca/
RUN python3 -m venv /opt/zenoh \
 && { cat /etc/ssl/certs/ca-certificates.crt; find /tmp/ca -name '*.crt' -exec cat {} +; } > /tmp/bundle.pem \
 && PIP_CERT=/tmp/bundle.pem /opt/zenoh/bin/pip install --no-cache-dir --disable-pip-version-check \
    "eclipse-zenoh==${ZENOH_VERSION}" \
 && rm -rf /tmp/ca /tmp/bundle.pem
COPY stand-in/zenoh/router.py /opt/zenoh/router.py
RUN useradd --system --uid 10002 --no-create-home zenoh
USER 10002
EXPOSE 7447 8000
STOPSIGNAL SIGTERM
ENTRYPOINT ["/opt/zenoh/bin/python", "/opt/zenoh/router.py"]
CMD ["-l", "tcp/0.0.0.0:7447"]
