# robocell services and cell simulator, one image for all of them (docker-compose.yml picks the
# command). Build from the repository root:  docker build -f deploy/Dockerfile -t robocell .
#
# Two stages: the builder has a compiler (pybullet builds from source when no wheel fits) and makes
# wheels of robocell and every dependency; the runtime stage installs those wheels offline and
# needs no network afterwards beyond the Zenoh router it is told to connect to.
FROM python:3.11-slim AS builder
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
RUN apt-get update \
 && apt-get install -y --no-install-recommends build-essential \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY pyproject.toml README.md LICENSE ./
COPY lfd ./lfd
COPY schemas ./schemas
COPY services ./services
COPY cell_sim ./cell_sim
COPY bench ./bench
COPY ros2 ./ros2
COPY robocell ./robocell
RUN pip wheel --wheel-dir /wheels ".[sim,kinematics]"

FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 MPLBACKEND=Agg MPLCONFIGDIR=/tmp/matplotlib
COPY --from=builder /wheels /tmp/wheels
RUN pip install --no-index --find-links /tmp/wheels "robocell[sim,kinematics]" \
 && rm -rf /tmp/wheels \
 && useradd --system --uid 10001 --home-dir /var/lib/robocell --shell /usr/sbin/nologin robocell \
 && mkdir -p /var/lib/robocell/store /var/lib/robocell/out \
 && chown -R robocell:robocell /var/lib/robocell
# Named volumes mounted here start with this ownership, so the unprivileged user can write them.
VOLUME ["/var/lib/robocell/store"]
USER robocell
WORKDIR /var/lib/robocell
CMD ["robocell", "--help"]
