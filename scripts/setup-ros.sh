#!/usr/bin/env bash
# Middleware for the ROS 1 robot tests, an explicit system step (root or sudo for apt-get;
# .ci/run runs it, scripts/test.sh only with SETUP_ROS=1), idempotent and quick when done:
#  * Debian's ROS 1 packages (rospy, rosmaster, message packages, roslaunch/rostopic tools);
#  * a second venv, .venv-ros1, on Debian's /usr/bin/python3 with --system-site-packages (rospy
#    imports only there), with this project installed editable plus its "ros" extra.
# Cyclone DDS (ROS 2 transport) comes from PyPI ("ros" / "test" extras) into .venv.
set -euo pipefail
cd "$(dirname "$0")/.."

PKGS=(python3-rospy python3-rosmaster python3-geometry-msgs python3-nav-msgs python3-std-msgs
      python3-roslaunch python3-rostopic python3-venv python3-pip)

missing=()
for p in "${PKGS[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
        missing+=("$p")
    fi
done
if [ ${#missing[@]} -gt 0 ]; then
    SUDO=""
    if [ "$(id -u)" -ne 0 ]; then
        if command -v sudo >/dev/null; then SUDO="sudo"; else
            echo "setup-ros.sh: need root (or sudo) to install: ${missing[*]}" >&2; exit 1
        fi
    fi
    echo "setup-ros.sh: installing ${missing[*]}"
    $SUDO apt-get update -q
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends \
        "${missing[@]}"
fi

# ROS 1 venv on Debian's python (rospy is a Debian package, not on PyPI)
VENV=.venv-ros1
if [ ! -x "$VENV/bin/python" ]; then
    /usr/bin/python3 -m venv --system-site-packages "$VENV"
fi
stamp="$VENV/.mobius-installed-$(sha256sum pyproject.toml | cut -c1-16)"
if [ ! -f "$stamp" ] || ! "$VENV/bin/python" -c "import rospy, mobius_formation" 2>/dev/null; then
    "$VENV/bin/python" -m pip install -q --upgrade pip
    "$VENV/bin/python" -m pip install -q -e ".[ros]"
    rm -f "$VENV"/.mobius-installed-*
    touch "$stamp"
fi
"$VENV/bin/python" -c "import rospy, geometry_msgs.msg, rosmaster, mobius_formation.robot" \
    || { echo "setup-ros.sh: the ROS 1 venv cannot import rospy/mobius_formation" >&2; exit 1; }
echo "setup-ros.sh: ROS 1 ($VENV) ready"
