#!/usr/bin/env bash
# The Python package's tests: builds and installs `adanav` from source (pip + maturin) into
# a virtual environment, with the test dependencies (pytest, gymnasium, numpy, Ray), then
# runs the pytest suites. The venv is $ADANAV_VENV (default: .venv at the repository root)
# and is reused between runs.
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${ADANAV_VENV:-.venv}"
python="${PYTHON:-python3}"
if [ ! -x "$venv/bin/python" ]; then
    "$python" -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --upgrade pip
"$venv/bin/python" -m pip install --quiet "./python[test,ray]"
# From the repository root, not python/: there `import adanav` (and Ray's workers, which
# add the driver's directory to their path) would find the sources without the extension.
"$venv/bin/python" -m pytest -q python/tests "$@"
