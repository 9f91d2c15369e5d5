#!/usr/bin/env bash
# Coverage-guided fuzzing of qbc's readers (cargo-fuzz, libFuzzer, AddressSanitizer) on the
# nightly toolchain; the project itself builds on stable. Results go to RELIABILITY.md by hand.
#
#   bash scripts/fuzz.sh [SECONDS_PER_TARGET] [TARGET...]
#
# Each target runs until 10^6 executions or SECONDS_PER_TARGET (default 600), on inputs of at
# most 64 KiB (the seed logs are megabytes: cut, they still reach every record kind and run a
# hundred times faster), with an RSS limit of 512 MB and a 512 MB cap on any single
# allocation, so over-allocation is a finding too;
# AddressSanitizer reports a stack overflow (deep recursion) as a crash. Crashing inputs land in
# fuzz/artifacts/TARGET/; each becomes a regression test that runs on stable in `cargo test`.
set -euo pipefail
cd "$(dirname "$0")/.."
seconds="${1:-600}"
shift || true
fixtures="${QBC_FIXTURES:-$(pwd)/../shared/fixtures}"

if ! cargo +nightly fuzz --version >/dev/null 2>&1; then
  cargo +nightly install cargo-fuzz --locked --version 0.13.2
fi
cd fuzz
# The seeds need no sanitizer: a plain release build of the generator.
cargo +nightly run --quiet --release --bin seeds -- "$fixtures" corpus
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
  mapfile -t targets < <(cargo +nightly fuzz list)
fi
mkdir -p logs
ulimit -s 8192
# AddressSanitizer keeps 256 MB of freed memory in quarantine (to catch use after free); with
# the dataset target's corpus that alone passed the 512 MB RSS limit while the live heap was
# 35 MB (a false out-of-memory, 2026-12-20). 64 MB keeps the RSS limit meaningful.
export ASAN_OPTIONS="${ASAN_OPTIONS:-quarantine_size_mb=64}"
for t in "${targets[@]}"; do
  [ "$t" = seeds ] && continue
  echo "== $t"
  cargo +nightly fuzz run "$t" "corpus/$t" -- \
    -runs=1000000 -max_total_time="$seconds" -max_len=65536 \
    -rss_limit_mb=512 -malloc_limit_mb=512 -print_final_stats=1 \
    2>&1 | tee "logs/$t.log" | grep -E "^(#[0-9]+ +DONE|stat::|==[0-9]+==ERROR|SUMMARY)" || true
done
