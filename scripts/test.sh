#!/usr/bin/env bash
# README's test command: the Rust tests, then the Python package `informarl`
# built from this checkout (python/, maturin) and its pytest suite.
#
#   scripts/test.sh
#
# Needs Python >= 3.9 with pip and the packages of python/requirements-test.txt
# (`python3 -m pip install -r python/requirements-test.txt`); says so and
# stops if any is missing. PYTHON=... picks another interpreter.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)

cargo test --workspace --release

py=${PYTHON:-python3}
if ! command -v "$py" >/dev/null 2>&1; then
    echo "scripts/test.sh: no Python interpreter '$py': install Python >= 3.9 with pip to run the Python tests" >&2
    exit 1
fi
missing=$("$py" - <<'PYEOF'
import importlib.util
need = {"maturin": "maturin", "pytest": "pytest", "numpy": "numpy", "gymnasium": "gymnasium",
        "pettingzoo": "pettingzoo", "safetensors": "safetensors"}
print(" ".join(pkg for mod, pkg in need.items() if importlib.util.find_spec(mod) is None))
PYEOF
)
if [ -n "$missing" ]; then
    echo "scripts/test.sh: the Python tests need these packages, missing here: $missing" >&2
    echo "  install them with: $py -m pip install -r python/requirements-test.txt" >&2
    exit 1
fi

echo "scripts/test.sh: building and installing the Python package (pip install ./python)"
PIP_ROOT_USER_ACTION=ignore "$py" -m pip install --disable-pip-version-check --no-build-isolation --no-deps \
    --force-reinstall ./python

# From the repository root, `import informarl` is the installed package (python/informarl lacks the extension).
"$py" -m pytest -q "$root/python/tests"
