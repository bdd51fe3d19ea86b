#!/usr/bin/env bash
# The SR-versus-calls frontier of a trained UAR block against fixed intervals, with paired
# statistics: every row is an `adanav eval` run on the same episodes, and `adanav compare`
# pairs each against the base and against the interval of matched calls.
#
#   scripts/frontier.sh RUN_DIR OUT [TEXT] [LIMIT] [SPLIT]
#
# RUN_DIR: an `adanav train --out` directory; OUT: where the rows go; TEXT: model (default)
# or oracle / oracle:Q (privileged ground truth: rows marked so in their run.json);
# LIMIT: episodes (default 1000); SPLIT: default val_unseen (budget thresholds are always
# chosen on val_seen). INTERVALS, BUDGETS override the rows (space-separated lists).
# Resumable: rerun the same command and finished rows are kept (eval --resume).
set -euo pipefail
run=${1:?usage: scripts/frontier.sh RUN_DIR OUT [TEXT] [LIMIT] [SPLIT]}
out=${2:?usage: scripts/frontier.sh RUN_DIR OUT [TEXT] [LIMIT] [SPLIT]}
text=${3:-model}
limit=${4:-1000}
split=${5:-val_unseen}
intervals=${INTERVALS:-"2 5 10 20 40"}
budgets=${BUDGETS:-"1 2 3 5"}
bin=${ADANAV:-target/release/adanav}
mkdir -p "$out"
row() { # name, then eval flags
    local name=$1; shift
    if [ -f "$out/$name/metrics.json" ]; then return; fi
    echo "== $name" >&2
    "$bin" eval --model embedded --split "$split" --limit "$limit" --batch 16 \
        --reasoning-text "$text" --out "$out/$name" --resume "$@" > "$out/$name.log" 2>&1
}
row none --reasoning none
row always --reasoning always
for n in $intervals; do row "every-$n" --reasoning "every-$n"; done
row prior --reasoning prior --uar "$run"
row adanav --reasoning adanav --uar "$run"
for b in $budgets; do row "adanav-b$b" --reasoning adanav --uar "$run" --budget "$b"; done
# Paired statistics: every row against the base, and the budget rows against each interval.
variants=()
for d in "$out"/*/; do
    n=$(basename "$d")
    [ "$n" = none ] || variants+=(--variant "$d")
done
"$bin" compare --base "$out/none" "${variants[@]}" --json "$out/vs-none.json" > "$out/vs-none.md"
for n in $intervals; do
    v=()
    for b in $budgets; do v+=(--variant "$out/adanav-b$b"); done
    "$bin" compare --base "$out/every-$n" "${v[@]}" --json "$out/vs-every-$n.json" \
        > "$out/vs-every-$n.md"
done
cat "$out/vs-none.md"
