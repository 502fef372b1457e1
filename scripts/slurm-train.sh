#!/usr/bin/env bash
# Data-parallel training on a Slurm cluster: one rank per node, each with the node's cores as
# threads, all training one policy (docs/TRAINING.md, "Data-parallel over MPI"). Build once on
# the shared filesystem the nodes see, then submit from the repository root:
#   cargo build --release --features mpi
#   sbatch --nodes=8 scripts/slurm-train.sh runs/teacher-8 --seed 2
# The run folder must be on that shared filesystem (rank 0 writes it, every rank reads its
# checkpoints). `--resume-or-start` makes a requeued or resubmitted job go on from the newest
# checkpoint; resume with the same node count to stay bit-exact (another count that divides
# env.num_envs resumes too, with fresh curricula). env.num_envs (1024 in the recipe) must be a
# multiple of the node count. Inside an allocation `mpirun dppo train …` works the same.
#SBATCH --job-name=dppo-train
#SBATCH --nodes=4
#SBATCH --ntasks-per-node=1
#SBATCH --cpus-per-task=2
#SBATCH --time=12:00:00
#SBATCH --requeue
#SBATCH --output=%x-%j.out
set -euo pipefail
run_dir="${1:?usage: sbatch scripts/slurm-train.sh RUN_DIR [dppo train options]}"
shift
config="${DPPO_CONFIG:-recipes/teacher.toml}"
srun --mpi=pmix target/release/dppo train --config "$config" \
  --threads "${SLURM_CPUS_PER_TASK:-2}" --resume-or-start --out "$run_dir" "$@"
