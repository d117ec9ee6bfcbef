#!/usr/bin/env bash
# The test command (README): installs what the tests need, builds the workspace once in the
# release profile (the integration tests start the real operator binaries), runs every test.
set -euo pipefail
cd "$(dirname "$0")/.."

# The independent MCAP reader and JSON-schema validator the recording tests compare against.
python3 -m pip install --quiet --disable-pip-version-check -r binaries/cli/tests/py/requirements.txt

# Debian packages: a ROS 1 master, rostopic and rospy + genpy for the Baxter bridge's ros1 test
# (Debian's own ROS packages; they run on /usr/bin/python3), and OpenSSL's headers with
# pkg-config, which the ROS 1 client's HTTP stack builds against; user-mode QEMU, whose
# emulated CPU without AVX-512 the MRD's CPUID test runs on.
if ! { [ -x /usr/bin/rosmaster ] && [ -x /usr/bin/rostopic ] && [ -x /usr/bin/qemu-x86_64 ] &&
       /usr/bin/python3 -c 'import rospy, genpy, sensor_msgs.msg' 2>/dev/null &&
       pkg-config --exists openssl 2>/dev/null; }; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
        python3-rosmaster python3-rostopic python3-sensor-msgs python3-genpy python3-genmsg \
        libssl-dev pkg-config qemu-user >/dev/null
fi

cargo build --release --workspace --all-targets --locked
cargo nextest run --release --workspace --locked --no-fail-fast
