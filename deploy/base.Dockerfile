# aisle's local base image, built by deploy/build-base-image.sh (not by compose): a
# debootstrapped Debian with python3, and a virtual environment in /opt/aisle holding aisle's
# runtime dependencies, installed from wheels fetched on the host (no index is reachable here).
ARG OS_IMAGE=aisle-os:bookworm
FROM ${OS_IMAGE}
COPY requirements.txt /tmp/base/requirements.txt
COPY wheels /tmp/base/wheels
RUN python3 -m venv /opt/aisle \
    && /opt/aisle/bin/pip install --no-cache-dir --no-index --find-links /tmp/base/wheels \
        -r /tmp/base/requirements.txt \
    && rm -rf /tmp/base
# Images built on this one install from nowhere but what they copy in: pip fails fast
# instead of waiting for an index it cannot reach.
ENV VIRTUAL_ENV=/opt/aisle \
    PATH=/opt/aisle/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    PIP_NO_INDEX=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    LANG=C.UTF-8
