# @package hydra.launcher
# hydra/launcher=slurm_example: an example of the hydra-submitit-launcher plugin on a SLURM
# cluster (pip install -e ".[slurm]"). Copy it (e.g. to conf/hydra/launcher/slurm_mycluster.yaml)
# and set partition, account, time and resources for your cluster, or override them on the
# command line: hydra.launcher.partition=long hydra.launcher.timeout_min=240. See docs/scaleout.md.
# (Named slurm_example so it does not shadow the plugin's own hydra/launcher=submitit_slurm.)
defaults:
  - submitit_slurm
  - _self_

partition: cpu            # sbatch --partition
timeout_min: 120          # sbatch --time, minutes; an interrupted sweep is re-run with resume=true
cpus_per_task: 4          # sbatch --cpus-per-task (fuzzy_vi/numpy threads + SNGP)
mem_gb: 8                 # sbatch --mem
tasks_per_node: 1
nodes: 1
array_parallelism: 64     # at most this many array jobs of the sweep run at once
max_num_timeout: 0        # no automatic requeue: re-run the sweep with resume=true instead
# Commands run in the sbatch script before the job starts, e.g. activating the environment:
setup:
  - source ${oc.env:ESRL_VENV,.venv}/bin/activate
# submitit's pickles and SLURM logs of every job (%j: SLURM job id)
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
