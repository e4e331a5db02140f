#!/usr/bin/env bash
# Boot the Debian kernel under QEMU (TCG: nested KVM hangs on these machines) with virtme-ng,
# which mounts the host filesystem in the guest, create vcan0 and run the tests marked
# `socketcan` there with the host's Python. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
# The interpreter's own path (a venv's bin/python stays a venv only when called by that path).
PY=$("${PYTHON:-python3}" -c "import sys; print(sys.executable)")
KERNEL=$(ls /boot/vmlinuz-* | sort -V | tail -1)
ARGS="${*:-}"
# The guest is slow (numpy/mujoco imports take ~15 s): functional tests only, no timing.
CMD="modprobe vcan && modprobe can-raw && ip link add dev vcan0 type vcan && ip link set up vcan0 \
 && cd $(pwd) && HANDBUS_VCAN=vcan0 $PY -m pytest -q -m socketcan -p no:cacheprovider $ARGS; echo \"guest-pytest-exit=\$?\""
LOG=$(mktemp)
timeout 1800 vng --disable-kvm --force-9p -r "$KERNEL" --user root --memory 2G --exec "$CMD" 2>&1 | tee "$LOG"
code=$(grep -o 'guest-pytest-exit=[0-9]*' "$LOG" | tail -1 | cut -d= -f2)
rm -f "$LOG"
if [ -z "$code" ]; then echo "vcan guest did not report a pytest result"; exit 1; fi
if [ "$code" = 5 ]; then echo "no socketcan tests collected"; exit 1; fi
exit "$code"
