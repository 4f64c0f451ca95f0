#!/usr/bin/env bash
# One GPU session in one call: the CUDA tests, then the benchmarks whose targets need a GPU, results into
# ${OUT:-benchmarks/results} (named after the card). Run from the repository root with warpvh importable
# (e.g. PYTHONPATH=/tmp/site after the install of ../shared/GPU.md). Each step has its own time limit, so one
# slow step does not lose the others' results; per-step logs go next to the JSON files.
set -u
out="${OUT:-benchmarks/results}"
card="$(nvidia-smi --query-gpu=name --format=csv,noheader | head -1 | tr 'A-Z ' 'a-z-' | tr -cd 'a-z0-9-')"
mkdir -p "$out"
step() {  # step NAME SECONDS COMMAND...
    local name=$1 limit=$2
    shift 2
    echo "== $name (limit ${limit}s)"
    timeout "$limit" "$@" >"$out/$name-$card.log" 2>&1
    echo "   exit $? ; last lines:"
    grep -v '^Module' "$out/$name-$card.log" | tail -6
}
step cuda-tests 300 bash -c 'cd tests && python3 -m pytest -m cuda -q -p no:cacheprovider'
step independent 200 python3 benchmarks/bench_independent.py --device cuda:0 --parts targets --out "$out/independent-$card.json"
step engine 300 python3 benchmarks/bench_engine.py --device cuda:0 --out "$out/engine-$card.json"
step optimize 300 python3 benchmarks/bench_optimize.py --device cuda:0 --out "$out/optimize-$card.json"
