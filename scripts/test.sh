#!/usr/bin/env bash
# The test command (README): installs what the tests need, builds the workspace once in the
# release profile (the integration tests start the real operator binaries), runs every test.
set -euo pipefail
cd "$(dirname "$0")/.."

# The independent MCAP reader and JSON-schema validator the recording tests compare against.
python3 -m pip install --quiet --disable-pip-version-check -r tests/py/requirements.txt

cargo build --release --workspace --locked
cargo nextest run --release --workspace --locked --no-fail-fast
