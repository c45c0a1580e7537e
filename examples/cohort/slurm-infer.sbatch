#!/bin/bash
# Photos and videos (folders or lists of frames) → B3D-99 angles for a cohort, as a Slurm job
# array: 16 tasks, one GPU each, every task running its shard of the manifest into one shared
# output folder (docs/cohorts.md#slurm).
#
# Submit the array, then the merge as a job that waits for every task, failed ones included
# (afterany: merge is what lists the failed and missing inputs):
#
#   export COHORT=/shared/lab/cohort       # manifest, inputs and outputs, seen by every node
#   export WEIGHTS=/shared/lab/weights/sam3d.safetensors   # docs/infer.md: where it comes from
#   ARRAY_JOB=$(sbatch --parsable examples/cohort/slurm-infer.sbatch | cut -d';' -f1)
#   sbatch --dependency=afterany:$ARRAY_JOB --job-name=b3d-merge --time=00:30:00 \
#       --output=b3d-merge_%j.log \
#       --wrap "b3d-wgpu merge --manifest $COHORT/manifest-infer.txt --out $COHORT/out/infer"
#
# Re-submitting the same array later is safe: rows already done (outputs unchanged since) are
# skipped, failed rows and rows of killed tasks are retried. `B3D_REDO=1` reprocesses all.
# Optional: HEAD=head.safetensors (the biomechanical head), RIG=rig.safetensors (when the
# checkpoint holds no MHR rig), B3D_SIF=b3d-wgpu.sif (run through Apptainer, see slurm-fit.sbatch).

#SBATCH --job-name=b3d-infer
#SBATCH --array=0-15
#SBATCH --gres=gpu:1
#SBATCH --cpus-per-task=4
#SBATCH --mem=32G
#SBATCH --time=08:00:00
#SBATCH --output=b3d-infer_%A_%a.log
#SBATCH --export=ALL

set -euo pipefail

: "${COHORT:?set COHORT to the cohort folder (manifest and outputs) before sbatch}"
: "${WEIGHTS:?set WEIGHTS to the SAM-3D-Body checkpoint (.safetensors) before sbatch}"
MANIFEST=${MANIFEST:-$COHORT/manifest-infer.txt}
OUT=${OUT:-$COHORT/out/infer}

if [[ -n "${B3D_SIF:-}" ]]; then
    # --nv binds the NVIDIA driver; wgpu needs its Vulkan ICD, which some Apptainer versions do
    # not bind: bind the host's file where the loader looks. The host environment (SLURM_*)
    # passes into the container by default: no --cleanenv, or the shard is lost.
    ICD=/usr/share/vulkan/icd.d/nvidia_icd.json
    BIND=("--bind" "$COHORT" "--bind" "$(dirname "$WEIGHTS")")
    [[ -e $ICD ]] && BIND+=("--bind" "$ICD:/etc/vulkan/icd.d/nvidia_icd.json")
    B3D=(apptainer exec --nv "${BIND[@]}" "$B3D_SIF" b3d-wgpu)
else
    B3D=(b3d-wgpu)
fi

ARGS=(--weights "$WEIGHTS")
[[ -n "${RIG:-}" ]] && ARGS+=(--rig "$RIG")
[[ -n "${HEAD:-}" ]] && ARGS+=(--head "$HEAD")
[[ -n "${B3D_REDO:-}" ]] && ARGS+=(--redo)

# The shard comes from the environment: b3d-wgpu reads SLURM_ARRAY_TASK_ID minus
# SLURM_ARRAY_TASK_MIN out of SLURM_ARRAY_TASK_COUNT, so task k of --array=0-15 runs rows
# k, k+16, k+32, … of the manifest. The same, spelled out (right for an array starting at 0):
#   "${B3D[@]}" infer --manifest "$MANIFEST" --out "$OUT" "${ARGS[@]}" \
#       --shard "${SLURM_ARRAY_TASK_ID}/${SLURM_ARRAY_TASK_COUNT}"
# Slurm gives each task one GPU (--gres=gpu:1) and hides the others, so the default adapter is
# that GPU; --adapter NAME (or B3D_ADAPTER) picks among several. Per-row boxes and frame rates
# come from the manifest's `boxes` and `fps` columns when it is a CSV (docs/cohorts.md).
echo "task ${SLURM_ARRAY_TASK_ID} of ${SLURM_ARRAY_TASK_COUNT} on $(hostname)"
"${B3D[@]}" info
exec "${B3D[@]}" infer --manifest "$MANIFEST" --out "$OUT" "${ARGS[@]}"
