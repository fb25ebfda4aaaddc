#!/bin/sh
# colcon on the venv's ROS 2 wheels (make venv copies this to .venv/bin/colcon).
#
# colcon itself lives in .venv/colcon (requirements-colcon.txt, installed without its
# dependencies); the venv is the underlay: its share/ holds the wheels' CMake configs and
# ament index, so CMAKE_PREFIX_PATH and AMENT_PREFIX_PATH end with it, and VIRTUAL_ENV makes
# CMake's FindPython3 take the venv's interpreter (the one the wheels are built for).
V=$(cd "$(dirname "$0")/.." && pwd)
if [ ! -d "$V/colcon/colcon_core" ]; then
    echo "colcon: $V/colcon is missing (make venv installs it)" >&2
    exit 2
fi
case ":${CMAKE_PREFIX_PATH:-}:" in
    *":$V:"*) ;;
    *) CMAKE_PREFIX_PATH="${CMAKE_PREFIX_PATH:+$CMAKE_PREFIX_PATH:}$V" ;;
esac
case ":${AMENT_PREFIX_PATH:-}:" in
    *":$V:"*) ;;
    *) AMENT_PREFIX_PATH="${AMENT_PREFIX_PATH:+$AMENT_PREFIX_PATH:}$V" ;;
esac
PYTHONPATH="$V/colcon${PYTHONPATH:+:$PYTHONPATH}"
VIRTUAL_ENV="$V"
export CMAKE_PREFIX_PATH AMENT_PREFIX_PATH PYTHONPATH VIRTUAL_ENV
exec "$V/bin/python" "$V/colcon/bin/colcon" "$@"
