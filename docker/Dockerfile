# The same set-up the README runs, on a plain Debian 12 / Python 3.11 base.
# (No Docker engine exists on the build machines of this project; this file is not built in CI.)
FROM python:3.11-slim-bookworm

RUN apt-get update \
 && apt-get install -y --no-install-recommends \
      build-essential cmake git make \
      libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 libosmesa6 blender \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /workspace
COPY . /workspace

# scripts/setup.sh: .venv from the lock requirements/requirements.txt (the same file, hash-checked
# with pip --require-hashes), photo textures (apt-get download + pip download), colcon build of
# ros2_ws/. `make test` and `make walk` run it first anyway. The lock pins the CPU build of torch
# (torch==2.13.0+cpu), which PyPI does not carry: the build machines keep it in /opt/wheels, an
# image gets it from PyTorch's CPU wheel index.
ENV PIP_FIND_LINKS=https://download.pytorch.org/whl/cpu/torch/
RUN bash scripts/setup.sh

ENV MUJOCO_GL=egl
CMD ["make", "walk"]
