# Source it (do not run it): puts the project's virtual environment where the `ros2`
# command line looks, for a shell with ROS 2 Jazzy's ros2cli (and, after `colcon build`,
# `source install/setup.bash` first):
#
#   source tools/env.sh          # or: . tools/env.sh
#   ros2 interface show sensor_msgs/msg/JointState
#
# - PATH: the venv's bin (its python, with rclpy, numba, mujoco, pinocchio ...);
# - AMENT_PREFIX_PATH: the venv itself: the pip-installed ROS packages (rclpy,
#   sensor_msgs, diagnostic_msgs, ...) register in <venv>/share/ament_index;
# - PYTHONPATH: the venv's site-packages and this checkout (robot_impedance, sim_bridge).
# Existing entries are kept (an installed workspace stays first on AMENT_PREFIX_PATH).
# The venv is ROBOT_IMPEDANCE_VENV, else .venv of the checkout (tools/venv.sh creates it).
_ri_root="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")/.." && pwd)"
_ri_venv="${ROBOT_IMPEDANCE_VENV:-$_ri_root/.venv}"
if [ ! -x "$_ri_venv/bin/python" ]; then
  echo "tools/env.sh: no virtual environment at $_ri_venv (bash tools/run_tests.sh or source tools/venv.sh creates it)" >&2
else
  _ri_site="$("$_ri_venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
  _ri_prepend() {  # _ri_prepend VAR DIR: DIR first in VAR, once
    local cur="${!1:-}"
    case ":$cur:" in *":$2:"*) ;; *) export "$1=$2${cur:+:$cur}" ;; esac
  }
  _ri_append() {   # _ri_append VAR DIR: DIR last in VAR, once
    local cur="${!1:-}"
    case ":$cur:" in *":$2:"*) ;; *) export "$1=${cur:+$cur:}$2" ;; esac
  }
  _ri_prepend PATH "$_ri_venv/bin"
  _ri_append AMENT_PREFIX_PATH "$_ri_venv"
  _ri_append PYTHONPATH "$_ri_site"
  _ri_append PYTHONPATH "$_ri_root"
  unset -f _ri_prepend _ri_append
  unset _ri_site
fi
unset _ri_root _ri_venv
