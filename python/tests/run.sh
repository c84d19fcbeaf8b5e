#!/bin/sh
# The Python package's tests, as a user meets the package: built by maturin, installed
# into a fresh virtual environment, and tested from outside the source tree against the
# real servo-server ($SERVO_SERVER) and servo CLI ($SERVO_CLI). Needs python3 (3.9 or
# later) with venv, and PyPI (or pip's cache) for maturin, numpy and pytest.
set -eu
python_dir=$(cd "$(dirname "$0")/.." && pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
python3 -m venv "$work/venv"
"$work/venv/bin/pip" install --quiet --disable-pip-version-check "maturin>=1.7,<2" numpy pytest
"$work/venv/bin/maturin" build --quiet --manifest-path "$python_dir/Cargo.toml" --out "$work/wheels"
"$work/venv/bin/pip" install --quiet --disable-pip-version-check "$work"/wheels/*.whl
mkdir "$work/tests"
cp "$python_dir"/tests/*.py "$work/tests/"
cp -r "$python_dir/examples" "$work/examples"
cd "$work"
"$work/venv/bin/python" -m pytest -q -p no:cacheprovider tests "$@"
