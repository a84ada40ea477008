#!/usr/bin/env bash
# The shipped Case 2 curriculum (dc50 -> dc100 -> dc200 -> sweep sectors) for one arm and one seed, each stage
# started from the previous stage's planner.pt in RUNS_DIR/<recipe>-s<SEED>. Rerunning it resumes: it starts at the
# latest stage whose run folder exists (a finished stage returns at once, a stopped one goes on from its last chunk;
# a folder carried as state.json + planner.pt alone resumes at its step), so the earlier stages' folders need not
# be kept. Usage: benchmarks/curriculum.sh l6|h67 SEED [RUNS_DIR]   (ARMAIT: the armait command, default .venv's)
set -euo pipefail
arm=${1:?arm: l6 (attention-only) or h67 (the MAIT hybrid mait-cpu-6-h67)}
seed=${2:?seed}
runs=${3:-runs}
case "$arm" in l6 | h67) ;; *) echo "curriculum.sh: arm must be l6 or h67, got '$arm'" >&2; exit 2 ;; esac
[[ "$seed" =~ ^[0-9]+$ ]] || { echo "curriculum.sh: SEED must be a non-negative integer, got '$seed'" >&2; exit 2; }
armait=${ARMAIT:-.venv/bin/armait}
# recipe, env steps, chunk; each stage after the first starts from the one before it
stages=("dc50-$arm 31164400 1000000" "dc100-$arm 15000000 500000" "dc200-$arm 2000000 200000"
    "dcsec-$arm 8000000 500000") # the sector recipes set the distance prior (alpha 3) themselves
first=0
for i in "${!stages[@]}"; do
    read -r recipe _ _ <<<"${stages[$i]}"
    [[ -f "$runs/$recipe-s$seed/state.json" ]] && first=$i
done
for ((i = first; i < ${#stages[@]}; i++)); do
    read -r recipe steps chunk <<<"${stages[$i]}"
    init=()
    if ((i > 0)); then
        read -r previous _ _ <<<"${stages[$((i - 1))]}"
        init=(--set "init_from=$runs/$previous-s$seed/planner.pt")
    fi
    "$armait" train-planner --recipe "$recipe" --out "$runs/$recipe-s$seed" --timesteps "$steps" --chunk "$chunk" \
        --pyvrp-s 5 --seed "$seed" "${init[@]}"
done
