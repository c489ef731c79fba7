# Run the benchmark on a SLURM cluster through Snakemake's executor plugin
# (snakemake-executor-plugin-slurm, installed by `make install`):
#
#   export MBESREG_SLURM_ACCOUNT=<your account> MBESREG_SLURM_PARTITION=<a CPU partition>
#   export MBESREG_SLURM_GPU_PARTITION=<a GPU partition>   # optional, see train_model
#   snakemake --workflow-profile profiles/slurm -n         # dry run, then without -n
#
# Step by step, what each number is based on, and how it was tested against a real
# scheduler (`make test-slurm`): profiles/slurm/README.md. Every key says why it is here.

# The placeholders: account and partitions come from the environment, read when the profile
# is parsed. Unset, Snakemake stops before anything runs, its last line saying which
# variable to set. (YTE templating, https://yte-template-engine.github.io: the profile is
# processed by YTE because of __use_yte__; `?expr` is a Python expression.)
__use_yte__: true
__definitions__:
  - import os
  - |
    def site(var, what, fallback=None):
        value = os.environ.get(var, "").strip() or (fallback and os.environ.get(fallback, "").strip())
        if not value:
            raise ValueError(
                f"profiles/slurm: set {var} to your {what} "
                f"(export {var}=...; see profiles/slurm/README.md)"
            )
        # quoted: Snakemake evaluates resource values as Python, and a partition named
        # e.g. `all` or `long` must stay a string
        return repr(value)

# The executor plugin: each job (or job group, below) becomes one sbatch submission.
executor: slurm
# Submissions in the queue at once.
jobs: 100
# With the slurm executor, `cores` caps the CPUs of ONE submission (Snakemake treats _cores
# as a per-group limit there, not a cluster-wide one). 1, because a bundle of jobs (the
# groups below) runs its jobs one after another: the plugin's job step starts them with
# `--jobs 1` (snakemake-executor-plugin-slurm 2.8.0 / -jobstep 0.6.1, seen in the
# submissions' logs). A bundle then asks for 1 CPU, its largest job's memory and the sum
# of its jobs' runtimes, which is what it uses. Every rule is single-threaded.
cores: 1
default-resources:
  slurm_account: ?site("MBESREG_SLURM_ACCOUNT", "SLURM account")
  slurm_partition: ?site("MBESREG_SLURM_PARTITION", "SLURM partition for CPU jobs")
  # MB and minutes for any rule not listed under set-resources
  mem_mb: 1000
  runtime: 30
# Per rule: memory from the measured peak RSS (docs/performance.md, "Memory", the
# workflow's benchmark: records, results/<survey>/benchmarks/) with >= 40 % headroom;
# runtime (minutes) from the measured wall times at paper scale, or from the bound the
# config puts on a job. Threads are the rules' own (1 everywhere, which the benchmark
# records as the `threads` of every prediction): not changed here.
set-resources:
  # paper scale: 709 MB, 31 min for the whole survey (188,568 pings)
  simulate_survey:
    mem_mb: 1500
    runtime: 90
  # 637 MB at paper scale
  build_cube:
    mem_mb: 1500
    runtime: 30
  # 303 MB at paper scale
  submaps:
    mem_mb: 1000
    runtime: 30
  # 225 MB at paper scale (a train level, 7263 pairs)
  pairs:
    mem_mb: 1000
    runtime: 30
  # Learned methods' training asks for a GPU (the rule's own gpu=1 unless benchmark.device
  # is cpu; the plugin passes --gpus=1), so it goes to the GPU partition (default: the CPU
  # one). Host memory: 2.3 GB peak for the cpu-profile BathyNN on the CPU; full-profile DGR
  # training on a CPU needs >= 5.2 GB (its weights and Adam moments), on a GPU they sit in
  # device memory. Runtime: the cpu profile took 14-27 min per model on 2 CPU cores; the
  # full profile on a GPU was not measured here: 12 h is a ceiling, not an estimate.
  train_model:
    slurm_partition: ?site("MBESREG_SLURM_GPU_PARTITION", "SLURM partition with GPUs", "MBESREG_SLURM_PARTITION")
    mem_mb: 8000
    runtime: 720
  import_weights:
    mem_mb: 2000
    runtime: 10
  # One shard (benchmark.shard_size pairs, default 20). Peak 602 MB for the classical
  # methods at paper scale (fpfh_4dof), 1788 MB for the learned ones (full-profile DGR
  # inference on the CPU): the learned methods' shards read a model (input.model). A
  # bundle's memory is its largest job's, and its job step also holds Snakemake's own
  # process (about 0.45 GB): a bundle of two fpfh shards of the tiny config reached
  # 1.06 GB in the step, so the classical shards ask for 1500 MB.
  # Runtime: typical paper-scale shards take 2-4 min (gicp: 20 x 9.5 s median); a pair
  # that runs past benchmark.pair_timeout_s (default 300 s) is killed, so 60 min holds 11
  # timeouts in one shard, and the retry (attempt 2) gets 120 min, above the worst case of
  # 20 x 300 s. Raise it with shard_size or pair_timeout_s. gpu: 0 keeps the bundled shards
  # on CPU nodes (learned inference with benchmark.device auto then runs on the CPU); for
  # GPU inference see the README.
  predict_shard:
    mem_mb: "2500 if hasattr(input, 'model') else 1500"
    runtime: "60 * attempt"
    gpu: 0
  # One shard's descriptors of one learned model (the shards of predict_shard), read by
  # the prediction shards of every method of that model: the model's inference alone, so
  # the memory of a learned shard and at most its runtime.
  descriptors:
    mem_mb: 2500
    runtime: "60 * attempt"
    gpu: 0
  # 390 MB at paper scale (one method, all five levels, 4720 pairs; ~2 min)
  metrics:
    mem_mb: 1000
    runtime: 30
  summary:
    mem_mb: 1000
    runtime: 10
  summary_figure:
    mem_mb: 1000
    runtime: 10
  # reads every method's predictions and runs the learned models on the example pair
  # (800 MB with the zoo's models at the default scale; full-profile DGR alone 1.8 GB)
  example_pair_figure:
    mem_mb: 3000
    runtime: 30
  trajectory_figure:
    mem_mb: 1000
    runtime: 10
# Job grouping: the many short jobs go to the scheduler in bundles. Every predict_shard job
# is its own connected component of its method's group "predict-<method>" (shards do not
# depend on each other), and group-components lets one submission hold 8 shards of one
# method (4 of the per-method metrics jobs). The groups are per method because a two-stage
# method's shards read its coarse method's gathered predictions: a bundle holding shards
# of both would wait on a job outside itself (gather_predictions) that waits on the bundle,
# and Snakemake refuses such a group. At paper scale that is 236 shards x 15 methods = 3540
# prediction jobs in 450 submissions, and 15 metrics jobs in 4. A bundle runs its jobs one
# after another (see `cores` above): 1 CPU, up to 2.5 GB, up to 8 x 60 min for the
# predictions (at paper scale typically 15-30 min), 4 x 30 min for the metrics. Snakemake
# refuses a group whose jobs ask for different strings (partition), so every predict_shard
# job asks for the CPU partition (gpu: 0 above). A model's descriptors jobs (one per shard,
# read by the shards of every method of that model) go 8 to a submission in their own group
# "descriptors-<set>".
groups:
  descriptors: descriptors-{descriptor_set}
  predict_shard: predict-{method}
  metrics: metrics
group-components:
  predict-{method}: 8
  descriptors-{descriptor_set}: 8
  metrics: 4
# Shared filesystem between login and compute nodes (the SLURM default).
shared-fs-usage: [persistence, input-output, sources, source-cache, software-deployment,
                  storage-local-copies]
# A job that failed on a node is retried once (node failures are not our bugs).
retries: 1
# Compute nodes see files late on network filesystems.
latency-wait: 60
# Keep independent branches going when one job fails.
keep-going: true
# As in profiles/default: after a hard kill, the outputs of the jobs that were running are
# deleted and rerun instead of stopping the run as "incomplete" (cancel the killed run's
# SLURM jobs first, see the README).
rerun-incomplete: true
show-failed-logs: true
# The greedy scheduler, as in profiles/default (the ILP one solves an integer program at
# every scheduling step).
scheduler: greedy
