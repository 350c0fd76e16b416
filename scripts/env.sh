# Source me: the ROS environment of this checkout (venv + colcon install), localhost DDS only.
_cdpr_root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
# shellcheck disable=SC1091
source "$_cdpr_root/.venv/bin/activate"
# shellcheck disable=SC1091
source "$_cdpr_root/install/setup.bash"
export AMENT_PREFIX_PATH="$AMENT_PREFIX_PATH:$VIRTUAL_ENV"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
# A domain of this shell's own unless the caller chose one (0..101 are valid with Fast DDS).
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$(( ($$ % 90) + 10 ))}
export PYTHONPATH="$_cdpr_root${PYTHONPATH:+:$PYTHONPATH}"
unset _cdpr_root
