#!/usr/bin/env bash
# kill -9 matrix: each writing command is killed at several points of its run, over an existing
# output (the "old" one) and over none; afterwards the output must be the old one, byte for
# byte, or a complete new one, and a rerun must succeed. Then two writers to one output: one
# must fail at once and the other's output must be whole.
#
# Usage: bench/kill_matrix.sh [WORKDIR]   (uses target/release/dreamitate; build it first)
# Prints one line per case and a summary; exits non-zero if any case failed.
set -uo pipefail
cd "$(dirname "$0")/.."
bin=$PWD/target/release/dreamitate
work=${1:-$(mktemp -d)}
mkdir -p "$work"
cd "$work" || exit 1
fails=0
cases=0

say() { printf '%-58s %s\n' "$1" "$2"; }

# A tree's fingerprint: every file's path and checksum.
fingerprint() { (cd "$1" && find . -type f -print0 | sort -z | xargs -0 sha1sum) 2>/dev/null; }

# Checks that $1 is a complete output of kind $2 (episode, bank, dataset, model, run).
complete() {
  local dir=$1 kind=$2
  case $kind in
    episode) python3 - "$dir" <<'EOF'
import json, os, sys
d = sys.argv[1]; m = json.load(open(os.path.join(d, "episode.json")))
for v in range(len(m["views"])):
    for i in range(len(m["frames"])):
        for k in ("rgb", "depth"):
            assert os.path.exists(os.path.join(d, f"cam{v}", k, f"{i:06}.png"))
EOF
    ;;
    bank) python3 - "$dir" <<'EOF'
import json, os, sys
d = sys.argv[1]; b = json.load(open(os.path.join(d, "bank.json")))
assert b["crops"]
for c in b["crops"]:
    assert os.path.exists(os.path.join(d, c["rgba"])) and os.path.exists(os.path.join(d, c["depth"]))
EOF
    ;;
    dataset) python3 - "$dir" <<'EOF'
import json, os, sys
d = sys.argv[1]; a = json.load(open(os.path.join(d, "annotations.json")))
assert a["images"]
for im in a["images"]:
    assert os.path.exists(os.path.join(d, "images", im["file_name"]))
    assert os.path.exists(os.path.join(d, im["depth_file"]))
EOF
    ;;
    model) test -s "$dir/config.json" && test -s "$dir/model.safetensors" ;;
    run) test -s "$dir/run.json" && test -s "$dir/controller.json" ;;
  esac
}

# No staging folders, moved-aside outputs or lock files may be left once a rerun finished.
no_leftovers() {
  local out=$1 name parent
  name=$(basename "$out"); parent=$(dirname "$out")
  ! ls -a "$parent" | grep -qE "^($name\.partial|$name\.old-|$name\.lock|\.$name\..{6}\.tmp)"
}

# kill_case KIND OUT DELAY FORCE CMD... : runs CMD, kills it with SIGKILL after DELAY seconds,
# checks old-or-new, then reruns it to completion (with its replace flag FORCE) and checks the
# output is whole and nothing was left beside it.
kill_case() {
  local kind=$1 out=$2 delay=$3 force=$4; shift 4
  local before verdict
  before=$(fingerprint "$out")
  "$@" "$force" >/dev/null 2>&1 &
  local pid=$!
  sleep "$delay"
  local when="after it finished"
  kill -9 "$pid" 2>/dev/null && when="mid-run"
  wait "$pid" 2>/dev/null
  cases=$((cases + 1))
  if [ ! -e "$out" ]; then
    if [ -z "$before" ]; then verdict="ok (no output, as before)"; else verdict="FAIL (old output lost)"; fi
  elif [ "$(fingerprint "$out")" = "$before" ]; then
    verdict="ok (old output intact)"
  elif complete "$out" "$kind"; then
    verdict="ok (complete new output)"
  else
    verdict="FAIL (partial output)"
  fi
  if ! "$@" "$force" >/dev/null 2>&1 || ! complete "$out" "$kind" || ! no_leftovers "$out"; then
    verdict="$verdict; FAIL (the rerun did not give a whole output)"
  fi
  case $verdict in *FAIL*) fails=$((fails + 1)) ;; esac
  say "$kind: kill -9 at ${delay}s, $when ($([ -n "$before" ] && echo over old || echo fresh))" "$verdict"
}

# Inputs every command needs.
"$bin" sim background --task block-on-block --placements 12 --out bg0 >/dev/null 2>&1 || { echo "cannot record bg0"; exit 1; }
"$bin" bank create --episode bg0 --background-frame 0 --frames 1,2 --labels blue_cube,red_cube \
  --out bank0 >/dev/null 2>&1 || { echo "cannot create bank0"; exit 1; }
"$bin" sim demo --task block-on-block --seed 1 --out demo0 >/dev/null 2>&1 || { echo "cannot record demo0"; exit 1; }

for delay in 0.5 2 5; do
  rm -rf bg bank ds model run
  kill_case episode bg "$delay" --force "$bin" sim background --task block-on-block --placements 120 --out bg
  kill_case episode bg "$delay" --force "$bin" sim background --task block-on-block --placements 120 --seed 2 --out bg
  kill_case bank bank "$delay" --overwrite "$bin" bank create --episode bg0 --background-frame 0 --frames 1,2,3,4,5,6,7,8,9,10,11,12 \
    --labels blue_cube,red_cube --out bank
  kill_case bank bank "$delay" --overwrite "$bin" bank create --episode bg0 --background-frame 0 --frames 2,3,4,5,6,7,8,9,10,11,12 \
    --labels blue_cube,red_cube --out bank
  kill_case dataset ds "$delay" --overwrite "$bin" dream --bank bank0 --backgrounds bg0 --count 3000 --out ds
  kill_case dataset ds "$delay" --overwrite "$bin" dream --bank bank0 --backgrounds bg0 --count 3000 --seed 5 --out ds
  kill_case model model "$delay" --overwrite "$bin" detector train --bank bank0 --backgrounds bg0 --steps 300 \
    --batch 2 --checkpoint-every 20 --width 96 --height 72 --out model
  kill_case run run "$delay" --overwrite "$bin" learn --task block-on-block --demo demo0 --iterations 1 \
    --samples 3 --render 0 --out run
  kill_case model model "$delay" --overwrite "$bin" detector train --bank bank0 --backgrounds bg0 --steps 300 --seed 1 \
    --batch 2 --checkpoint-every 20 --width 96 --height 72 --out model
  kill_case run run "$delay" --overwrite "$bin" learn --task block-on-block --demo demo0 --iterations 1 --seed 1 \
    --samples 3 --render 0 --out run
done

# Two writers to one output, the second started while the first writes.
rm -rf ds2
"$bin" dream --bank bank0 --backgrounds bg0 --count 3000 --out ds2 >/dev/null 2>&1 &
first=$!
sleep 1
"$bin" dream --bank bank0 --backgrounds bg0 --count 3000 --overwrite --out ds2 >second.log 2>&1
second=$?
wait "$first"; first_rc=$?
cases=$((cases + 1))
if [ "$first_rc" = 0 ] && [ "$second" != 0 ] && grep -q "another process" second.log && complete ds2 dataset; then
  say "dataset: two writers to one --out" "ok (the second failed at once, the first is whole)"
else
  say "dataset: two writers to one --out" "FAIL (first rc $first_rc, second rc $second)"
  fails=$((fails + 1))
fi

echo "$cases cases, $fails failed (work folder $work)"
[ "$fails" = 0 ]
