# mbesreg: every learned method of the paper + GICP, as two-stage methods (an overlay for the
# default config; give it after config/config.yaml, Snakemake merges the two key by key):
#
#   snakemake --cores 2 --configfile config/config.yaml config/two-stage-learned.yaml
#
# The same survey and results folder as the default run, so only these three methods run
# (their coarse stages are the default config's zoo models; their descriptors are computed
# again). Not in the default config: together they add about 4 min to its 10 on 2 cores.
# fcgf_4dof_gicp and fpfh_4dof_gicp are in the default config already.
methods:
  dgr_gicp: {adapter: two_stage, params: {coarse: dgr, fine: gicp_small}}
  predator_4dof_gicp: {adapter: two_stage, params: {coarse: predator_4dof, fine: gicp_small}}
  bathynn_4dof_gicp: {adapter: two_stage, params: {coarse: bathynn_4dof, fine: gicp_small}}
