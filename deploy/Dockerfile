# The aisle image: one image for the router and every service (the command picks which).
#
#   docker build -f deploy/Dockerfile .                                    # python:3.11-slim
#   docker build -f deploy/Dockerfile --build-arg BASE_IMAGE=aisle-base:bookworm .
#
# BASE_IMAGE defaults to the standard python:3.11-slim (dependencies from PyPI). Without a
# container registry, deploy/build-base-image.sh makes aisle-base:bookworm, which already holds
# the dependencies in /opt/aisle and sets PIP_NO_INDEX=1, so nothing here reaches an index.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

ENV VIRTUAL_ENV=/opt/aisle \
    PATH=/opt/aisle/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    LANG=C.UTF-8

# A virtual environment (the local base image already has one) with a setuptools new
# enough for pyproject.toml's build-system, so aisle builds without build isolation.
RUN if [ ! -x /opt/aisle/bin/python ]; then python3 -m venv /opt/aisle; fi \
    && pip install --no-cache-dir "setuptools>=68" wheel

# An unprivileged user; /var/lib/aisle is where the gateway keeps its database (a named
# volume in compose.yaml: a fresh volume takes this directory's owner).
RUN useradd --system --uid 10001 --home-dir /var/lib/aisle --create-home aisle \
    && mkdir -p /etc/aisle && chown aisle:aisle /var/lib/aisle
COPY deploy/zenoh /etc/aisle/zenoh
WORKDIR /var/lib/aisle
ENTRYPOINT ["aisle"]
CMD ["--help"]

# The dependencies, in their own layer: rebuilt only when pyproject.toml changes.
COPY pyproject.toml /src/
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('/src/pyproject.toml', 'rb'))['project']['dependencies']))" > /tmp/requirements.txt \
    && pip install --no-cache-dir -r /tmp/requirements.txt \
    && rm /tmp/requirements.txt

# The code last: a change to services/ rebuilds only these layers.
COPY README.md /src/
COPY services /src/services
RUN pip install --no-cache-dir --no-build-isolation --no-deps /src \
    && rm -rf /src/build /src/*.egg-info \
    && python -c "import services.cli"
USER aisle
