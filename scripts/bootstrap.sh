#!/usr/bin/env bash
# Create the project environment on a fresh machine: system packages (Debian), Python >= 3.12 venv,
# microdisp installed editable with its point-cloud and acquisition (PIPython) extras and the dev
# dependency group. Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}

need_apt=()
command -v chromium >/dev/null 2>&1 || need_apt+=(chromium)
command -v pdftoppm >/dev/null 2>&1 || need_apt+=(poppler-utils)
for lib in libpango-1.0-0 libpangoft2-1.0-0 libusb-1.0-0 fonts-dejavu-core; do
  dpkg -s "$lib" >/dev/null 2>&1 || need_apt+=("$lib")
done
if [ ${#need_apt[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "bootstrap: installing Debian packages: ${need_apt[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_apt[@]}" >/dev/null
  else
    echo "bootstrap: please install these Debian packages: ${need_apt[*]}" >&2
  fi
fi

find_python() {
  local candidate
  for candidate in python3.12 python3.13 python3; do
    if command -v "$candidate" >/dev/null 2>&1 \
      && "$candidate" -c 'import sys; sys.exit(sys.version_info < (3, 12))' 2>/dev/null; then
      command -v "$candidate"; return 0
    fi
  done
  for candidate in "${PYENV_ROOT:-$HOME/.pyenv}"/versions/3.12*/bin/python3 \
                   "${PYENV_ROOT:-$HOME/.pyenv}"/versions/3.13*/bin/python3; do
    if [ -x "$candidate" ]; then echo "$candidate"; return 0; fi
  done
  return 1
}

if [ ! -x "$VENV/bin/python" ]; then
  PYTHON=$(find_python) || { echo "bootstrap: Python >= 3.12 not found" >&2; exit 1; }
  echo "bootstrap: creating $VENV with $PYTHON"
  "$PYTHON" -m venv "$VENV"
fi
# constraints.txt pins every package to the versions of a tested environment (make constraints),
# so that make demo, make test and CI resolve the same versions from day to day;
# MICRODISP_UNCONSTRAINED=1 installs the newest versions pyproject.toml allows instead.
constraints=()
if [ -f constraints.txt ] && [ -z "${MICRODISP_UNCONSTRAINED:-}" ]; then
  constraints=(-c constraints.txt)
fi
stamp="$VENV/.installed-$(cat pyproject.toml ${constraints[@]:+constraints.txt} | sha256sum | cut -c1-16)"
if [ ! -f "$stamp" ]; then
  echo "bootstrap: installing microdisp and its dependencies into $VENV ${constraints[*]:-(unconstrained)}"
  "$VENV/bin/python" -m pip install -q --upgrade "pip>=25.1"  # 25.1: dependency groups (PEP 735)
  "$VENV/bin/python" -m pip install -q "${constraints[@]}" -e ".[pointcloud,acquisition]" --group dev
  touch "$stamp"
fi
echo "bootstrap: environment ready ($("$VENV/bin/python" --version))"
