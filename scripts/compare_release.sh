#!/usr/bin/env bash
# Horse -> camel whole job (correspond + transfer of 10 poses, two CLI processes, OBJ
# output, one BLAS thread) for this tree and an earlier revision, interleaved so that both
# see the same machine load.
#
#   bash scripts/compare_release.sh [REV (default 952b64d, release 0.1.0)] [ROUNDS (2)]
#
# Needs ../shared/data (or DEFTRANSFER_DATA). Prints one line per job: tree, solver, seconds
# (and the two commands' seconds).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
rev=${1:-952b64d}
rounds=${2:-2}
data=${DEFTRANSFER_DATA:-$root/../shared/data}/sumner
old=$(mktemp -d)
trap 'rm -rf "$old"' EXIT
git -C "$root" archive "$rev" deftransfer | tar -x -C "$old"
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1

job() {  # label, PYTHONPATH, solver
    out=$(mktemp -d)
    start=$(date +%s.%N)
    PYTHONPATH=$2 python -m deftransfer correspond "$data/horse-poses/horse-reference.obj" \
        "$data/camel-poses/camel-reference.obj" "$data/markers-horse-camel.yml" \
        --out "$out" --no-html -q --solver "$3" >/dev/null
    middle=$(date +%s.%N)
    PYTHONPATH=$2 python -m deftransfer transfer --poses "$data"/horse-poses/horse-{01..10}.obj \
        --out "$out" --no-html -q --solver "$3" >/dev/null
    end=$(date +%s.%N)
    rm -rf "$out"
    printf '%s %s %.2f s (correspond %.2f s, transfer %.2f s)\n' "$1" "$3" \
        "$(echo "$end - $start" | bc)" "$(echo "$middle - $start" | bc)" \
        "$(echo "$end - $middle" | bc)"
}

for _ in $(seq "$rounds"); do
    for solver in cholmod splu; do
        job "$rev" "$old" "$solver"
        job this "$root" "$solver"
    done
    job this "$root" auto  # this tree's default (cvxopt's CHOLMOD when installed)
done
