# Source me: the project's venv plus the colcon workspace overlay.
_atrias_root=$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")/.." && pwd)
export VIRTUAL_ENV="$_atrias_root/.venv"
export PATH="$VIRTUAL_ENV/bin:$PATH"
export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
if [ -f "$_atrias_root/ros2_ws/install/setup.sh" ]; then
  COLCON_CURRENT_PREFIX="$_atrias_root/ros2_ws/install" . "$_atrias_root/ros2_ws/install/setup.sh"
else
  echo "ros2_ws is not built yet: run scripts/setup.sh (or make setup)" >&2
fi
# Headless offscreen rendering (Mesa llvmpipe) and DDS kept on this machine.
export MUJOCO_GL=${MUJOCO_GL:-egl}
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
unset _atrias_root
