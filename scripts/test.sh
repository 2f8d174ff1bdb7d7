#!/usr/bin/env bash
# The README's test command: make .venv, install torch (CPU) + magwarp with every extra,
# lint, build the docs site (warnings are errors), run the tests.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
. .venv/bin/activate
python -m pip install -q --upgrade pip
python -m pip install -q torch==2.13.0
python -m pip install -q -e ".[all]"
ruff check .
NO_MKDOCS_2_WARNING=1 mkdocs build --strict --quiet
python -m pytest -q "$@"
