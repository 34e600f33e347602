#!/usr/bin/env bash
# One-command setup, idempotent: .venv from the requirements lock (hash-checked), photo textures, and the
# colcon build of ros2_ws/. A second run skips every step whose inputs did not change.
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
VENV="$ROOT/.venv"
REQ="$ROOT/requirements/requirements.txt"
PYTHON=${PYTHON:-python3}
SECONDS=0

# System tools the build needs (all present on this project's Debian image; installed if not).
missing=()
command -v cmake >/dev/null || missing+=(cmake)
command -v g++ >/dev/null || missing+=(g++)
command -v dpkg-deb >/dev/null || missing+=(dpkg)
ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1' || missing+=(libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0)
# The second renderer (Blender Cycles, `make dataset-blender`); ATRIAS_NO_BLENDER=1 leaves it out.
[ "${ATRIAS_NO_BLENDER:-0}" = 1 ] || command -v blender >/dev/null || missing+=(blender)
if [ ${#missing[@]} -gt 0 ]; then
  echo "[setup] installing system packages: ${missing[*]}"
  apt-get update -qq && apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

if [ ! -x "$VENV/bin/python" ]; then
  echo "[setup] creating $VENV"
  "$PYTHON" -m venv "$VENV"
fi

req_hash=$(sha256sum "$REQ" | cut -d' ' -f1)
if [ "$(cat "$VENV/.requirements.sha256" 2>/dev/null)" != "$req_hash" ]; then
  echo "[setup] installing the locked requirements (first time: a few minutes)"
  # The venv takes about 2.4 GB, and pip unpacks each wheel under $TMPDIR (often the same disk) on
  # the way. A full disk fails in pip with "No space left on device", so say it first.
  free_kb=$(df -Pk "$ROOT" | awk 'NR==2 {print $4}')
  if [ "${free_kb:-0}" -lt 3500000 ]; then
    echo "[setup] WARNING: $((free_kb / 1024)) MB free under $ROOT; the locked requirements need about 3,500 MB"
  fi
  # PIP_PROGRESS_BAR etc. stay as the user has them; the filter drops pip's noise about
  # local mirror folders that do not exist on this machine.
  # The lock: exact versions, every file checked against its sha256 (pip refuses any other).
  # No wheel cache: it would keep a second copy of every download on the same disk.
  set +e
  "$VENV/bin/pip" install --disable-pip-version-check --no-cache-dir -q --require-hashes -r "$REQ" 2>&1 \
    | grep -v "is ignored: it is neither a file nor a directory"
  pip_status=${PIPESTATUS[0]}
  set -e
  if [ "$pip_status" -ne 0 ]; then
    echo "[setup] ERROR: pip could not install the lock $REQ (exit $pip_status; a hash mismatch is named above)"
    exit 1
  fi
  "$VENV/bin/python" -c "import rclpy, mujoco, casadi, cv2, torch, rosbags" \
    || { echo "[setup] ERROR: the locked requirements did not install"; exit 1; }
  echo "$req_hash" > "$VENV/.requirements.sha256"
fi

"$VENV/bin/python" "$ROOT/scripts/fetch_textures.py"

# Rebuild the workspace when anything colcon installs changed (python sources are linked by
# --symlink-install, so editing a .py file needs no rebuild).
src_hash=$(cd "$ROOT" && find src -type f ! -name '*.py' ! -path '*/__pycache__/*' -print0 \
  | sort -z | xargs -0 sha256sum | sha256sum | cut -d' ' -f1)
src_hash="$src_hash-$(cd "$ROOT" && find src -name '*.py' | sort | sha256sum | cut -d' ' -f1)"
if [ "$(cat "$ROOT/ros2_ws/install/.src.sha256" 2>/dev/null)" != "$src_hash" ]; then
  echo "[setup] colcon build in ros2_ws/"
  (
    cd "$ROOT/ros2_ws"
    export PATH="$VENV/bin:$PATH" AMENT_PREFIX_PATH="$VENV" CMAKE_PREFIX_PATH="$VENV"
    colcon --log-base log build --symlink-install --event-handlers console_cohesion- summary+ \
      --cmake-args -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF
  )
  echo "$src_hash" > "$ROOT/ros2_ws/install/.src.sha256"
fi

# `atrias` on PATH inside the venv: the project CLI with the workspace sourced.
cat > "$VENV/bin/atrias" <<SH
#!/usr/bin/env bash
. "$ROOT/scripts/env.sh"
exec python -m atrias_bringup.cli "\$@"
SH
chmod +x "$VENV/bin/atrias"

echo "[setup] done in ${SECONDS} s"
