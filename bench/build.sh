# Sourced by every bench script: one release build of one package set for all of them. Cargo
# unifies dependency features over the packages it builds, so two sets build two variants of
# the crates they share (a set of its own once started rebuilding the rerun stack); one set
# builds them once, and a second benchmark reuses the first one's build.
cargo build --release --quiet -p qbc -p qbc-ingest -p qbc-sim -p qbc-train --bin qbc \
  --example bench_logs --example jpeg_floor --example long_log --example bench_step
