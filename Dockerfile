# The localmap image: every service and tool, as `localmap <command>` (compose.yaml runs
# `scanner`, `mapper` and `view`). eclipse-zenoh, numpy and msgpack ship wheels for amd64 and
# arm64 (Raspberry Pi OS 64-bit, JetPack 5/6); the one thing compiled is our own: the memory's
# kernel (mapper_service/_memory_kernel.c), with a C compiler that is removed again after.
#
#   docker build -t localmap .
#   docker run --rm --device /dev/hokuyo localmap scanner --port /dev/hokuyo -m client -e tcp/ROUTER:7447
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# A non-root user in dialout (gid 20 on Debian, Ubuntu and Raspberry Pi OS alike), which may
# open the scanner that compose passes in (the udev rule gives /dev/hokuyo to dialout). Its uid
# must be able to read the secured profile's keys in ./certs (docs/deploy.md).
ARG LOCALMAP_UID=1000
RUN useradd --uid "${LOCALMAP_UID}" --user-group --groups dialout \
        --home-dir /nonexistent --no-create-home --shell /usr/sbin/nologin localmap

WORKDIR /opt/localmap/src
# The exact versions (and hashes) the demo and the tests ran, never whatever is newest that day;
# then the project itself, built by the locked setuptools.
COPY requirements.lock ./
RUN pip install --require-hashes --no-deps -r requirements.lock
COPY pyproject.toml setup.py README.md LICENSE ./
COPY common ./common
COPY scanner_service ./scanner_service
COPY mapper_service ./mapper_service
COPY localmap ./localmap
RUN apt-get update && apt-get install -y --no-install-recommends gcc libc6-dev \
    && pip install --no-deps --no-build-isolation . && pip check \
    && python -c "import mapper_service._memory_kernel" \
    && apt-get purge -y --auto-remove gcc libc6-dev && rm -rf /var/lib/apt/lists/* \
    && rm -rf /opt/localmap/src/build

USER localmap
WORKDIR /
# 8765: the web viewer (`localmap view --bind 0.0.0.0`).
EXPOSE 8765/tcp
ENTRYPOINT ["localmap"]
CMD ["--help"]
