#!/usr/bin/env bash
# The "universal" study of docs/MODEL_ZOO.md: is one model trained on random rigs as good on a
# rig it never saw as a model trained on that rig?
#
#   universal:       shelf + 800 random-rig steps (configs/universal.yaml)
#   universal_more:  + STEPS more random-rig steps (seed 1, lr 2.5e-4, cosine)
#   universal_long:  + LONG_STEPS more (seed 2, the same continuation)
#   universal_xl, universal_xl_b: each + XL_STEPS more from universal_long (seeds 3 and 4)
#   universal_soup:  the mean of universal_xl and universal_xl_b (`fastervoxelpose average`)
#   universal_cov:   + COV_STEPS more from universal_soup with the coverage input
#                    (model.overrides.coverage_input, its new weights starting at zero; seed 5)
#   universal_plain: the same continuation without it (the control of universal_cov)
#   matched_R:       shelf + 800 steps on rig R only (configs/matched/R.yaml: the universal recipe)
#   matched_R_more:  + STEPS more steps on R (the same continuation): the same compute as universal_more
#
# All are evaluated on the same held-out scenes of each rig (`eval --adapt`, seed 2000003, people
# from the held-out mocap trial 131_03, detector noise), and so is the shipped model of the rig
# (for Pose2Sim, which has none: shelf, adapted).
#
#   bash scripts/universal_study.sh all        # everything, two lanes in parallel (~4 h on 2 idle cores)
#   bash scripts/universal_study.sh universal  # one part: universal | universal_long | universal_xl
#                                              #   | universal_xl_b | soup | control R | eval R
#                                              #   | eval_long R | eval_xl R | shipped R
#                                              #   | coverage | eval_cov R
#
# Every run resumes from its newest checkpoint, and finished runs and evaluations are skipped, so
# an interrupted study continues where it stopped. Outputs: out/train/<run>/, and in out/eval/
# study_R.json (universal_more and matched_R_more), long_R.json, xl_R.json (universal_xl,
# universal_xl_b, universal_soup), shipped_R.json, cov_R.json (universal_cov, universal_plain).
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck disable=SC1091
. .venv/bin/activate
OUT=${OUT:-out}
STEPS=${STEPS:-2400}
LONG_STEPS=${LONG_STEPS:-3200}
XL_STEPS=${XL_STEPS:-6400}
COV_STEPS=${COV_STEPS:-6400}
SCENES=${SCENES:-200}
RIGS=(shelf campus panoptic pose2sim)
export GOMP_SPINCOUNT=${GOMP_SPINCOUNT:-3000}

eval_config() {
    case $1 in
        pose2sim) echo configs/eval/pose2sim.yaml ;;
        shelf | campus | panoptic) echo "configs/$1.yaml" ;;
        *) echo "unknown rig '$1' (expected one of ${RIGS[*]})" >&2; return 2 ;;
    esac
}

# done_already FILE: true (and says so) if FILE was already written by an earlier run.
done_already() {
    if [[ -f $1 ]]; then echo "done: $1"; return 0; fi
    return 1
}

# train OUTPUT_DIR ARGS...: a training run, resumed if it has checkpoints, skipped if finished.
train() {
    local dir=$1; shift
    done_already "$dir/final.safetensors" && return
    local resume=()
    if compgen -G "$dir/checkpoints/*" > /dev/null; then resume=(--resume); fi
    fastervoxelpose train --output "$dir" "${resume[@]}" "$@"
}

# continue_run FROM TO CONFIG SEED STEPS VAL_EVERY [ARGS...]: STEPS more steps from the final
# weights of run FROM (an absolute path: a relative model.init resolves against the config's
# folder); ARGS go to `fastervoxelpose train`.
continue_run() {
    local from=$1 to=$2 config=$3 seed=$4 steps=$5 val_every=$6
    shift 6
    train "$OUT/train/$to" --config "$config" --set "model.init=$(realpath "$OUT/train/$from/final.safetensors")" \
        --set "seed=$seed" --set "run.steps=$steps" --set optim.lr=2.5e-4 --set "run.val_every=$val_every" \
        --set run.time_limit_s=0 "$@"
}

# two_stages NAME CONFIG: the config as it is, then STEPS more steps.
two_stages() {
    train "$OUT/train/$1" --config "$2"
    continue_run "$1" "${1}_more" "$2" 1 "$STEPS" 800
}

universal() { two_stages universal configs/universal.yaml; }
universal_long() { continue_run universal_more universal_long configs/universal.yaml 2 "$LONG_STEPS" 1600; }
universal_xl() { continue_run universal_long universal_xl configs/universal.yaml 3 "$XL_STEPS" 1600; }
universal_xl_b() { continue_run universal_long universal_xl_b configs/universal.yaml 4 "$XL_STEPS" 1600; }
soup() {
    done_already "$OUT/train/universal_soup/final.safetensors" && return
    fastervoxelpose average --output "$OUT/train/universal_soup" "$OUT/train/universal_xl" "$OUT/train/universal_xl_b"
}

# the two continuations of the soup, side by side (one core each); fails if either fails
coverage() {
    local cov plain
    continue_run universal_soup universal_cov configs/universal.yaml 5 "$COV_STEPS" 1600 \
        --set model.overrides.coverage_input=true &
    cov=$!
    continue_run universal_soup universal_plain configs/universal.yaml 5 "$COV_STEPS" 1600 &
    plain=$!
    wait "$cov"
    wait "$plain"
}

control() {
    eval_config "$1" > /dev/null
    two_stages "matched_$1" "configs/matched/$1.yaml"
}

# eval_models NAME RIG MODEL...: the models on the same held-out scenes of RIG -> out/eval/NAME.json
eval_models() {
    local out=$OUT/eval/$1.json config models=()
    config=$(eval_config "$2")
    shift 2
    done_already "$out" && return
    for model in "$@"; do models+=(--model "$model"); done
    mkdir -p "$OUT/eval"
    fastervoxelpose eval "${models[@]}" --config "$config" --adapt --scenes "$SCENES" --threads 1 --json "$out"
}

evaluate() {
    eval_models "study_$1" "$1" "$OUT/train/universal_more/final.safetensors" "$OUT/train/matched_$1_more/final.safetensors"
}
evaluate_long() { eval_models "long_$1" "$1" "$OUT/train/universal_long/final.safetensors"; }
evaluate_xl() {
    eval_models "xl_$1" "$1" "$OUT/train/universal_xl/final.safetensors" "$OUT/train/universal_xl_b/final.safetensors" \
        "$OUT/train/universal_soup/final.safetensors"
}
evaluate_cov() {
    eval_models "cov_$1" "$1" "$OUT/train/universal_cov/final.safetensors" "$OUT/train/universal_plain/final.safetensors"
}
# evaluate_all RIG...: every evaluation of the study on each RIG
evaluate_all() {
    for rig in "$@"; do
        evaluate "$rig"; evaluate_long "$rig"; evaluate_xl "$rig"; evaluate_shipped "$rig"; evaluate_cov "$rig"
    done
}
evaluate_shipped() {
    local model=$1
    if [[ $1 == pose2sim ]]; then model=shelf; fi
    eval_models "shipped_$1" "$1" "$model"
}

case ${1:-} in
    universal) universal ;;
    universal_long) universal_long ;;
    universal_xl) universal_xl ;;
    universal_xl_b) universal_xl_b ;;
    soup) soup ;;
    control) control "${2:?control RIG}" ;;
    eval) evaluate "${2:?eval RIG}" ;;
    eval_long) evaluate_long "${2:?eval_long RIG}" ;;
    eval_xl) evaluate_xl "${2:?eval_xl RIG}" ;;
    shipped) evaluate_shipped "${2:?shipped RIG}" ;;
    coverage) coverage ;;
    eval_cov) evaluate_cov "${2:?eval_cov RIG}" ;;
    all)
        # two lanes of about equal length, one thread each
        ( universal; universal_long; control pose2sim ) &
        ( control shelf; control campus; control panoptic ) &
        wait
        universal_xl & universal_xl_b &
        wait
        soup
        coverage
        evaluate_all shelf campus &
        evaluate_all panoptic pose2sim &
        wait ;;
    *) sed -n '2,29p' "$0" >&2; exit 2 ;;
esac
