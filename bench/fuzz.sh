#!/usr/bin/env bash
# Long fuzz run of every reader: DREAMITATE_FUZZ_CASES cases (default 10,000) per proptest
# reader test, one crate after another, each under /usr/bin/time for its peak memory.
# Usage: [FUZZ_CRATES="core dream"] bench/fuzz.sh [CASES]; one line per crate: cases, result,
# peak RSS, wall time (and the failing case of a test that fails).
set -euo pipefail
cd "$(dirname "$0")/.."
cases=${1:-10000}
for crate in ${FUZZ_CRATES:-core dream detect imitate pipeline import}; do
  bin=$(cargo test --release -p "dreamitate-$crate" --test fuzz_readers --no-run 2>&1 |
    grep -o 'target/release/deps/fuzz_readers-[0-9a-f]*' | tail -1)
  log=$(mktemp)
  if DREAMITATE_FUZZ_CASES=$cases /usr/bin/time -v "$bin" --test-threads 1 >"$log" 2>&1; then
    status=ok
  else
    status=FAILED
  fi
  peak=$(grep 'Maximum resident set size' "$log" | awk '{print $NF}')
  tests=$(grep -c '^test .* ok$' "$log" || true)
  wall=$(grep 'Elapsed (wall clock)' "$log" | awk '{print $NF}')
  echo "$crate: $tests reader test(s) x $cases cases: $status, peak RSS ${peak} KiB, wall $wall"
  if [ "$status" != ok ]; then grep -E 'panicked|minimal failing|Test failed|memory allocation|signal' "$log" | head -20; fi
  rm -f "$log"
done
