#!/usr/bin/env bash
# Set up a fresh machine (Python 3.11, pip, root) and run the whole test suite:
#   0. a fresh virtual environment with the package and its test extras (pip's cache is kept),
#      the Debian packages, then a check of every tool the stages call;
#   1. layer contracts (import-linter), 2. host tests (virtual, udp_multicast, slcan over a pty,
#      Mosquitto), 3. SocketCAN tests on vcan0 inside a QEMU guest (the host kernel has no CAN).
# .ci/run calls exactly this script.
#
# The virtual environment is made anew on every run so that a dependency missing from
# pyproject.toml cannot hide behind one a developer installed by hand. PYTHON=/path/to/python
# runs in that interpreter's environment instead (quicker for a developer; not what CI does).
# HANDBUS_TEST_VENV sets where the fresh venv goes (default: /tmp/handbus-test-venv).
# Extra arguments go to the host pytest run.
set -euo pipefail
cd "$(dirname "$0")/.."

declare -a STAGES=()
stage_start() { STAGE_NAME=$1; STAGE_T0=$SECONDS; echo "== $1"; }
stage_end() {
  local dt=$((SECONDS - STAGE_T0))
  STAGES+=("$(printf '%-34s %5d s' "$STAGE_NAME" "$dt")")
  echo "-- $STAGE_NAME: ${dt} s"
}
summary() {
  local code=$?
  echo "== stage times"
  for s in "${STAGES[@]}"; do echo "   $s"; done
  echo "   total                              $(printf '%5d' "$SECONDS") s (exit $code)"
}
trap summary EXIT
die() { echo "test-all: $*" >&2; exit 1; }

# -- Debian packages: QEMU + a Debian kernel + kmod for the vcan guest, can-utils for
# cansend/candump, Mosquitto (broker + mosquitto_pub/sub) for the daemon tests (they start their
# own brokers), busybox for virtme-ng's guest init.
stage_start "Debian packages"
DEB_PACKAGES="qemu-system-x86 linux-image-amd64 kmod busybox-static can-utils mosquitto mosquitto-clients"
need=""
if command -v dpkg >/dev/null; then
  for p in $DEB_PACKAGES; do dpkg -s "$p" >/dev/null 2>&1 || need="$need $p"; done
fi
if [ -n "$need" ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "installing Debian packages:$need"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $need >/dev/null
  else
    die "missing Debian packages:$need (run as root, or: sudo apt-get install$need)"
  fi
fi
stage_end

# -- Python: a fresh venv every run (pip's download/wheel cache makes it quick).
stage_start "Python environment"
if [ -n "${PYTHON:-}" ]; then
  PY=$("$PYTHON" -c "import sys; print(sys.executable)")
  echo "using $PY (PYTHON given: its environment, not a fresh one)"
else
  VENV=${HANDBUS_TEST_VENV:-/tmp/handbus-test-venv}
  BASE=${HANDBUS_BASE_PYTHON:-python3}
  command -v "$BASE" >/dev/null || die "no $BASE on PATH: install Python 3.11 or set HANDBUS_BASE_PYTHON"
  rm -rf "$VENV"
  "$BASE" -m venv "$VENV" || die "could not create a venv at $VENV (Debian: apt-get install python3-venv)"
  PY=$VENV/bin/python
  echo "fresh virtual environment: $VENV"
fi
"$PY" -m pip install -q --disable-pip-version-check -e ".[test]"
stage_end

# -- every tool a stage calls, checked now so a missing one fails here and says which.
stage_start "tool check"
BIN=$(dirname "$PY")
missing=""
for tool in qemu-system-x86_64 mosquitto mosquitto_pub mosquitto_sub candump cansend modprobe busybox; do
  command -v "$tool" >/dev/null || missing="$missing $tool"
done
# virtme-ng comes from the test extras: it must be the venv's own, not one left on PATH.
[ -x "$BIN/vng" ] || missing="$missing vng(virtme-ng in the test extras)"
ls /boot/vmlinuz-* >/dev/null 2>&1 || missing="$missing /boot/vmlinuz-*(linux-image-amd64)"
"$PY" -c "import importlinter, pytest, hypothesis, mujoco, can, aiomqtt" 2>/dev/null \
  || missing="$missing python-test-dependencies(pip install -e .[test])"
[ -z "$missing" ] || die "missing tools:$missing"
echo "all tools present: qemu-system-x86_64 mosquitto mosquitto_pub mosquitto_sub candump cansend modprobe busybox vng kernel"
stage_end

stage_start "layer contracts (import-linter)"
"$BIN/lint-imports"
stage_end

stage_start "host test suite"
# The daemon tests start their own Mosquitto brokers (checked above): missing is a failure.
export HANDBUS_REQUIRE_MOSQUITTO=1
set +e
# --durations: the slowest tests in the log, where the suite's time goes (issue 15's goal).
"$PY" -m pytest -q -m "not socketcan" -p no:cacheprovider --durations=25 "$@"
host=$?
set -e
stage_end
if [ "$host" -ne 0 ] && [ "$host" -ne 5 ]; then exit "$host"; fi

# -- the package as a lab installs it: wheel + sdist built without warnings, the wheel in a
# fresh venv outside the checkout, the tools run from an empty directory.
stage_start "wheel outside the checkout"
PKG=$(mktemp -d /tmp/handbus-wheel.XXXXXX)
# PYTHONDONTWRITEBYTECODE (set on some machines) makes setuptools print "byte-compiling is
# disabled" warnings, which are about this shell, not the package: built without it.
env -u PYTHONDONTWRITEBYTECODE "$PY" -m build --sdist --wheel --outdir "$PKG/dist" . > "$PKG/build.log" 2>&1 \
  || { cat "$PKG/build.log"; die "python -m build failed"; }
if grep -iE "warning|deprecat" "$PKG/build.log" | grep -v "^ *$" > "$PKG/warnings.txt"; then
  cat "$PKG/warnings.txt"; die "the build printed warnings (above)"
fi
ls "$PKG/dist"
"${HANDBUS_BASE_PYTHON:-python3}" -m venv "$PKG/venv"
"$PKG/venv/bin/pip" install -q --disable-pip-version-check "$PKG"/dist/handbus-*.whl
mkdir "$PKG/empty"
(
  cd "$PKG/empty"
  # One import name: the wheel installs handbus and nothing else at the top level.
  "$PKG/venv/bin/python" - <<'PYCHECK'
import importlib.metadata as md
files = md.distribution("handbus").files
tops = sorted({f.parts[0] for f in files if not f.parts[0].endswith((".dist-info", ".data")) and f.parts[0] != ".."})
print("top-level names installed:", tops)
assert tops == ["handbus"], tops
PYCHECK
  "$PKG/venv/bin/handctl" rigs
  "$PKG/venv/bin/handctl" run --list
  "$PKG/venv/bin/hand-demo" --distance 0.005
)
rm -rf "$PKG"
stage_end

stage_start "SocketCAN stage (vcan0 in a QEMU guest)"
PATH="$BIN:$PATH" PYTHON="$PY" bash scripts/vcan-guest.sh
stage_end
