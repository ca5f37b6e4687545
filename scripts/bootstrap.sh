#!/usr/bin/env bash
# Creates ./.venv and installs the project into it (idempotent: skips pip when pyproject.toml
# has not changed since the last install). Usage: scripts/bootstrap.sh [--dev] [--browser]
set -euo pipefail
cd "$(dirname "$0")/.."
dev=0; browser=0
for a in "$@"; do
  case "$a" in
    --dev) dev=1 ;;
    --browser) browser=1 ;;
    *) echo "bootstrap: unknown option $a" >&2; exit 2 ;;
  esac
done
py=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "[bootstrap] creating .venv with $($py --version)"
  "$py" -m venv .venv
  .venv/bin/pip install -q --upgrade pip
fi
extras=""
stamp=".venv/.installed"
if [ "$dev" = 1 ]; then extras="[dev]"; stamp=".venv/.installed-dev"; fi
hash=$(sha256sum pyproject.toml | cut -c1-16)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$hash" ]; then
  echo "[bootstrap] installing dylema$extras into .venv"
  .venv/bin/pip install -q -e ".$extras"
  echo "$hash" > "$stamp"
fi
if [ "$browser" = 1 ] && [ ! -x /usr/bin/chromium ]; then
  echo "[bootstrap] installing Debian's chromium for the browser tests"
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  else
    sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  fi
fi
