# One image for every overseer service (router, supervisor, physics, planner, machines).
#
# No registry pulls: the base image is a local one (docker/base-image.sh debootstraps
# Debian bookworm, whose python3 is CPython 3.11, and `docker import`s it), and every
# Python package comes from a wheelhouse built on the host (docker/wheelhouse.sh).  The
# build context is staged by docker/build-image.sh:
#     wheels/   the wheelhouse            src/   des/, services/, models/, pyproject.toml
ARG BASE_IMAGE=overseer-base:bookworm
FROM ${BASE_IMAGE}

ARG UID=10001
RUN useradd --system --uid "${UID}" --user-group --create-home --home-dir /home/overseer \
        --shell /usr/sbin/nologin overseer \
    && mkdir -p /var/lib/overseer && chown overseer:overseer /var/lib/overseer

COPY wheels/ /tmp/wheels/
RUN python3 -m venv /opt/venv \
    && /opt/venv/bin/pip install --no-index --no-cache-dir --disable-pip-version-check /tmp/wheels/*.whl \
    && rm -rf /tmp/wheels \
    && /opt/venv/bin/python -c "import zenoh, mujoco, pinocchio, ompl, msgpack, pydantic, numpy, scipy"

# the source tree itself (models/ are data files that des and the services read beside it)
COPY src/ /opt/overseer/
RUN printf '#!/bin/sh\nexec /opt/venv/bin/python -m services.cli "$@"\n' > /usr/local/bin/overseer \
    && chmod 755 /usr/local/bin/overseer \
    && /opt/venv/bin/python -m compileall -q /opt/overseer/des /opt/overseer/services

ENV PATH=/opt/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    PYTHONPATH=/opt/overseer \
    PYTHONUNBUFFERED=1 \
    MUJOCO_GL=osmesa \
    PYOPENGL_PLATFORM=osmesa \
    OVERSEER_CELL=paper

USER overseer
WORKDIR /opt/overseer
VOLUME ["/var/lib/overseer"]
ENTRYPOINT ["/usr/bin/tini", "--", "/usr/local/bin/overseer"]
CMD ["--help"]
