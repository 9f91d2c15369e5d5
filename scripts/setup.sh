#!/usr/bin/env bash
# Installs what the build and the tests need beyond Cargo.toml. Idempotent.
# - cmake and nasm, with which the turbojpeg crate builds libjpeg-turbo (with its SIMD code)
#   from source;
# - the Python clients of the round-trip test (pyarrow, HF datasets, Pillow for its images);
# - Debian's Chromium, which renders the curation report in the browser test.
set -euo pipefail
missing=()
command -v cmake >/dev/null 2>&1 || missing+=(cmake)
command -v nasm >/dev/null 2>&1 || missing+=(nasm)
command -v chromium >/dev/null 2>&1 || missing+=(chromium)
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then apt=(apt-get); else apt=(sudo apt-get); fi
  "${apt[@]}" update -qq
  DEBIAN_FRONTEND=noninteractive "${apt[@]}" install -y -qq "${missing[@]}" >/dev/null
fi
python3 -m pip install --quiet --disable-pip-version-check \
  "pyarrow==26.0.1" "datasets==5.2.0" "pillow==13.0.0"
