# One image for every service of cf-uavs-mtst (router, world, UAV agents, the
# Rerun web viewer); deploy/compose.yaml picks the service with the command.
#
#   docker build -f deploy/Dockerfile -t cf-uavs-mtst .      (from the repository root)
#   docker run --rm cf-uavs-mtst check scenarios/hover.yaml
#
# The entrypoint is `mtst`: the container's command is an mtst subcommand
# (router, world, agent, run, check, schema). The viewer service overrides
# the entrypoint with `rerun`, which rerun-sdk installs.
FROM python:3.11-slim

# MuJoCo renders off-screen through EGL (MUJOCO_GL=egl); OSMesa is the
# software fallback (MUJOCO_GL=osmesa) on hosts without a GPU driver.
RUN apt-get update \
 && apt-get install -y --no-install-recommends libegl1 libgl1 libosmesa6 \
 && rm -rf /var/lib/apt/lists/*

ENV MUJOCO_GL=egl \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app
# The dependencies first, from pyproject.toml alone: that layer survives
# source edits. Then the project itself, without resolving them again.
COPY pyproject.toml README* ./
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" \
        > /tmp/requirements.txt \
 && pip install -r /tmp/requirements.txt \
 && rm /tmp/requirements.txt
COPY shared ./shared
COPY services ./services
RUN pip install --no-deps . && mtst --help > /dev/null
# rerun-sdk's `rerun` is a Python wrapper that runs the viewer binary as a
# child and does not pass SIGTERM on: point `rerun` at the binary itself, so
# that `docker compose stop` stops the viewer at once.
RUN ln -sf "$(python -c 'import os, rerun_cli; print(os.path.join(os.path.dirname(rerun_cli.__file__), "rerun"))')" \
        /usr/local/bin/rerun \
 && rerun --version
# Scenarios are read by path (mtst world scenarios/hover.yaml); compose mounts
# the host's scenarios/ over this copy so they can change without a rebuild.
COPY scenarios ./scenarios
COPY deploy/security ./deploy/security

# Results (metrics.json, run.rrd, logs) go under /results (a named volume in compose).
RUN mkdir -p /results
VOLUME ["/results"]

# 7447: Zenoh router; 9090/9876: Rerun web viewer and its gRPC proxy;
# 14561+: MAVLink UDP of the UAV agents (uavs.mavlink_base_port + id).
EXPOSE 7447 9090 9876

ENTRYPOINT ["mtst"]
CMD ["--help"]
