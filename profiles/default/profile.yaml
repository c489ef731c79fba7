# Workflow profile applied automatically to every run of this workflow (Snakemake >= 9.19;
# disable with --workflow-profile none). Only settings that are right everywhere live here;
# cluster settings go to profiles/slurm/.

# Two cores is this project's reference machine; override with --cores N.
cores: 2
# Show the log of a failed job on the terminal, so its one-line error is seen at once.
show-failed-logs: true
# Print the shell/script of failing jobs only, not of every job.
printshellcmds: false
# Keep going with independent jobs when one fails (one bad survey file stops its branch only).
keep-going: false
# After a hard kill (kill -9, a lost session), the outputs of the jobs that were running
# are marked incomplete; rerun those jobs instead of stopping with "incomplete files".
# Safe here: every output is a pure function of its inputs and parameters, and the writers
# rename complete files into place. (The lock of the killed run still needs --unlock.)
rerun-incomplete: true
# Wait this long for output files to appear on network filesystems (s).
latency-wait: 5
# The greedy scheduler: enough for this DAG, and it starts no solver; the ILP scheduler
# (available because PuLP comes with snakemake) solves an integer program at every
# scheduling step.
scheduler: greedy
