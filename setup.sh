#!/usr/bin/env bash
# kartvo set-up for a fresh Debian machine with Python >= 3.11.
#   ./setup.sh demo   install everything into .venv, then run the main job (`kartvo demo`)
#   ./setup.sh test   install everything into .venv, then run the whole test suite
#   ./setup.sh        install only
set -euo pipefail
cd "$(dirname "$0")"
what="${1:-install}"

# Open3D (3-D view/export) needs the system library libusb-1.0. Everything else works without it.
if ! /sbin/ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "setup: installing libusb-1.0-0 for Open3D (apt-get)"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1 \
      || { apt-get update -qq >/dev/null 2>&1 && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null; } \
      || echo "setup: could not install libusb-1.0-0; Open3D features stay off"
  else
    echo "setup: Open3D needs libusb-1.0; run:  sudo apt-get install libusb-1.0-0   (Open3D features stay off until then)"
  fi
fi

py="${PYTHON:-}"
if [ -z "$py" ]; then
  for c in python3.13 python3.12 python3.11 python3; do
    if command -v "$c" >/dev/null 2>&1 && "$c" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then py="$c"; break; fi
  done
fi
[ -n "$py" ] || { echo "setup: needs Python >= 3.11 (Debian: sudo apt-get install python3 python3-venv)"; exit 1; }
if [ ! -x .venv/bin/python ]; then
  "$py" -m venv .venv || { echo "setup: '$py -m venv' failed (Debian: sudo apt-get install python3-venv)"; exit 1; }
fi
.venv/bin/python -m pip install -q --upgrade pip >/dev/null
.venv/bin/python -m pip install -q -e '.[test]'

case "$what" in
  demo) exec .venv/bin/kartvo demo ;;
  test) exec .venv/bin/python -m pytest -q -n 2 --dist loadfile --durations=12 ;;
  install) echo "setup: done; run .venv/bin/kartvo --help" ;;
  *) echo "usage: ./setup.sh [demo|test]"; exit 2 ;;
esac
