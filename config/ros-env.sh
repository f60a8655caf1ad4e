# Source before anything that uses rclpy:  . config/ros-env.sh
# Keeps every DDS packet on 127.0.0.1 / shared memory and gives this shell its own domain
# (a copy of the project's verified recipe; the Fast DDS profile sits beside this file).
_orthocal_here="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")" && pwd)"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( (RANDOM % 101) + 1 ))}"
export FASTRTPS_DEFAULT_PROFILES_FILE="$_orthocal_here/fastdds-loopback.xml"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
unset _orthocal_here
