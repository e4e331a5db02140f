#!/usr/bin/env bash
# Set up a fresh machine (Python 3.11, pip, root) and run the whole test suite:
#   1. layer contracts (import-linter), 2. host tests (virtual, udp_multicast, slcan over a pty),
#   3. SocketCAN tests on vcan0 inside a QEMU guest (the host kernel has no CAN).
# .ci/run calls exactly this script.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3}
"$PY" -m pip install -q --disable-pip-version-check -e ".[test]"

# Debian packages: QEMU + a Debian kernel for the vcan guest, can-utils for cansend/candump,
# Mosquitto (broker + mosquitto_pub/sub) for the hand-daemon tests (they start their own brokers).
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  need=""
  for p in qemu-system-x86 linux-image-amd64 kmod busybox-static can-utils mosquitto mosquitto-clients; do
    dpkg -s "$p" >/dev/null 2>&1 || need="$need $p"
  done
  if [ -n "$need" ]; then
    echo "installing Debian packages:$need"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $need >/dev/null
  fi
fi

echo "== layer contracts (import-linter)"
"$PY" -c "import sys; from importlinter.cli import lint_imports_command; sys.argv = ['lint-imports']; lint_imports_command()"

echo "== host test suite"
# The daemon tests start their own Mosquitto brokers (installed above): missing is a failure.
export HANDBUS_REQUIRE_MOSQUITTO=1
set +e
"$PY" -m pytest -q -m "not socketcan" -p no:cacheprovider "$@"
host=$?
set -e
if [ "$host" -ne 0 ] && [ "$host" -ne 5 ]; then exit "$host"; fi

echo "== SocketCAN stage: vcan0 inside a QEMU guest"
bash scripts/vcan-guest.sh
