#!/usr/bin/env bash
# The held-out episode sets, reproducibly, into ${OUT:-out/sets}/NAME (scenes/ + episodes/bundled/...).
#
#   ho, hoc     the earlier held-out grid (seed 3000) and corridor (seed 4000) sets of bench/RESULTS.md,
#               at --off-room 0 --view-points sparse so they are byte for byte what those rows ran on
#               (the script checks the JSON against the digest recorded before either flag existed);
#   office_ho   office floors (--style office), off-room 0.15, dense view points;
#   offroom_ho  grid apartments with off-room 0.15, dense view points.
#   tune_cor    a TUNING set (stop 24): corridors, off-room 0.15, dense view points, seed 11000; decision
#               experiments are chosen on it and on bundled, never on the held-out sets above.
# The new sets' seeds (8000, 9000) were used by no test, calibration or tuning before they were written.
# Run a set with: python -m sim_harness run --episodes out/sets/NAME/episodes/bundled/bundled.json.gz
#                 --scenes out/sets/NAME/scenes ...
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
OUT=${OUT:-out/sets}

gen() {  # NAME ARGS...: generate one set afresh and print its counts
    local name=$1
    shift
    rm -rf "${OUT:?}/$name" "$OUT/$name.log"
    mkdir -p "$OUT"
    local line
    if ! line=$("$PY" -m sim_harness generate --out "$OUT/$name" "$@" 2>"$OUT/$name.log"); then
        cat "$OUT/$name.log" >&2
        exit 1
    fi
    echo "$name: ${line##*: } ($*)"
}

digest() {  # DIR: sha256 over the decompressed JSON of every file, in path order
    "$PY" - "$1" <<'PYEOF'
import gzip, hashlib, pathlib, sys
root, h = pathlib.Path(sys.argv[1]), hashlib.sha256()
for p in sorted(root.rglob("*.json.gz")):
    h.update(str(p.relative_to(root)).encode())
    h.update(gzip.decompress(p.read_bytes()))
print(h.hexdigest())
PYEOF
}

check() {  # NAME DIGEST: the set is the one the earlier results ran on
    if [ "$(digest "$OUT/$1")" = "$2" ]; then
        echo "$1: identical to the set bench/RESULTS.md ran on"
    else
        echo "$1: DIFFERS from the set bench/RESULTS.md ran on" >&2
        exit 1
    fi
}

gen ho --scenes 10 --episodes-per-scene 2 --seed 3000 --style grid --off-room 0 --view-points sparse
check ho 82dc6105fe7b99deb093b7291387cc189bfee1005e7191487bd313c92b347b5e
gen hoc --scenes 8 --episodes-per-scene 2 --seed 4000 --style corridor --off-room 0 --view-points sparse
check hoc 323ba8246c4cca0e67eed1be74987a055d6622237fe0fc626c2cb22db72ad523
gen office_ho --scenes 7 --episodes-per-scene 2 --seed 8000 --style office --off-room 0.15 --view-points dense
gen offroom_ho --scenes 8 --episodes-per-scene 2 --seed 9000 --style grid --off-room 0.15 --view-points dense
gen tune_cor --scenes 8 --episodes-per-scene 2 --seed 11000 --style corridor --off-room 0.15 --view-points dense
