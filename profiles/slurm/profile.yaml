# Run the benchmark on a SLURM cluster through Snakemake's executor plugin:
#   pip install snakemake-executor-plugin-slurm   (installed by `make install`)
#   snakemake --workflow-profile profiles/slurm
# Adjust the account and partition to your site; rule resources (threads, gpu) come from
# the rules themselves. Every key says why it is here.

# The executor plugin: each job becomes one sbatch submission.
executor: slurm
# Jobs in the queue at once (the paper-scale test set has ~240 prediction shards per method).
jobs: 100
# Your allocation and partition (site-specific: fill in or pass --default-resources).
default-resources:
  slurm_account: "your_account"
  slurm_partition: "your_partition"
  # Peak RSS of every job stays under 2 GB at paper scale (see README); leave headroom.
  mem_mb: 4000
  # Minutes: the slowest job (Open3D GICP over one 20-pair shard) takes well under an hour.
  runtime: 60
# Learned methods' jobs declare resources: gpu=1 (when benchmark.device is not cpu);
# the plugin maps that to --gpus. Set a partition with GPUs for them:
set-resources:
  train_model:
    slurm_partition: "your_gpu_partition"
# Shared filesystem between login and compute nodes (the SLURM default).
shared-fs-usage: [persistence, input-output, sources, source-cache, software-deployment,
                  storage-local-copies]
# A job that failed on a node is retried once (node failures are not our bugs).
retries: 1
# Compute nodes see files late on network filesystems.
latency-wait: 60
# Keep independent branches going when one job fails.
keep-going: true
show-failed-logs: true
