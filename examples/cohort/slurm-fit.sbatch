#!/bin/bash
# Fit a cohort of marker trials as a Slurm job array: 16 tasks, one GPU each, every task fitting
# its shard of the manifest into one shared output folder (docs/cohorts.md#slurm).
#
# Submit the array, then the merge as a job that waits for every task, failed ones included
# (afterany: merge is what lists the failed and missing inputs):
#
#   export COHORT=/shared/lab/cohort       # manifest, inputs and outputs, seen by every node
#   ARRAY_JOB=$(sbatch --parsable examples/cohort/slurm-fit.sbatch | cut -d';' -f1)
#   sbatch --dependency=afterany:$ARRAY_JOB --job-name=b3d-merge --time=00:30:00 \
#       --output=b3d-merge_%j.log \
#       --wrap "b3d-wgpu merge --manifest $COHORT/manifest-fit.csv --out $COHORT/out/fit"
#
# Re-submitting the same array later is safe: rows already done (outputs unchanged since) are
# skipped, failed rows and rows of killed tasks are retried. `B3D_REDO=1` reprocesses all.
#
# Through the container instead of a binary on the nodes: build the image (Dockerfile), convert
# it once (`apptainer build b3d-wgpu.sif docker-daemon://b3d-wgpu:latest`) and export
# B3D_SIF=/shared/lab/b3d-wgpu.sif before submitting.

#SBATCH --job-name=b3d-fit
#SBATCH --array=0-15
#SBATCH --gres=gpu:1
#SBATCH --cpus-per-task=4
#SBATCH --mem=8G
#SBATCH --time=02:00:00
#SBATCH --output=b3d-fit_%A_%a.log
#SBATCH --export=ALL

set -euo pipefail

: "${COHORT:?set COHORT to the cohort folder (manifest and outputs) before sbatch}"
MANIFEST=${MANIFEST:-$COHORT/manifest-fit.csv}
OUT=${OUT:-$COHORT/out/fit}

if [[ -n "${B3D_SIF:-}" ]]; then
    # --nv binds the NVIDIA driver; wgpu needs its Vulkan ICD, which some Apptainer versions do
    # not bind: bind the host's file where the loader looks. The host environment (SLURM_*)
    # passes into the container by default: no --cleanenv, or the shard is lost.
    ICD=/usr/share/vulkan/icd.d/nvidia_icd.json
    BIND=("--bind" "$COHORT")
    [[ -e $ICD ]] && BIND+=("--bind" "$ICD:/etc/vulkan/icd.d/nvidia_icd.json")
    B3D=(apptainer exec --nv "${BIND[@]}" "$B3D_SIF" b3d-wgpu)
else
    B3D=(b3d-wgpu)
fi

REDO=()
[[ -n "${B3D_REDO:-}" ]] && REDO=(--redo)

# The shard comes from the environment: b3d-wgpu reads SLURM_ARRAY_TASK_ID minus
# SLURM_ARRAY_TASK_MIN out of SLURM_ARRAY_TASK_COUNT, so task k of --array=0-15 fits rows
# k, k+16, k+32, … of the manifest. The same, spelled out (right for an array starting at 0):
#   "${B3D[@]}" fit --manifest "$MANIFEST" --out "$OUT" \
#       --shard "${SLURM_ARRAY_TASK_ID}/${SLURM_ARRAY_TASK_COUNT}"
# Slurm gives each task one GPU (--gres=gpu:1) and hides the others, so the default adapter is
# that GPU; --adapter NAME (or B3D_ADAPTER) picks among several.
echo "task ${SLURM_ARRAY_TASK_ID} of ${SLURM_ARRAY_TASK_COUNT} on $(hostname)"
"${B3D[@]}" info
exec "${B3D[@]}" fit --manifest "$MANIFEST" --out "$OUT" --solver gpu "${REDO[@]}"
