#!/usr/bin/env bash
# Installs what the tests need beyond Cargo.toml: the Python clients of the round-trip test
# (pyarrow, HF datasets, Pillow for its image decoding). Idempotent.
set -euo pipefail
python3 -m pip install --quiet --disable-pip-version-check \
  "pyarrow==26.0.1" "datasets==5.2.0" "pillow==13.0.0"
