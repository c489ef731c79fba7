# mbesreg: the `fast` variant of config/paper-classical.yaml (an overlay: give both files,
# this one last; Snakemake merges them key by key):
#
#   snakemake --cores 2 --configfile config/paper-classical.yaml config/paper-classical-fast.yaml
#
# The same survey, pairs and methods, under another survey name (results/<name>/, so the
# faithful results stay), with one deviation from the authors' code: Open3D's
# point-to-plane ICP and GICP stop once a chunk of 25 iterations moves the estimate by less
# than 1 cm and 0.02 deg, or the last 4 chunks together by less than 5 cm and 0.05 deg
# (stall_iterations: 25, stall_window_chunks: 4, as gicp_small; the authors run all 2000
# iterations unless Open3D's own fitness / RMSE test of 1e-6 ends them, which it rarely does
# on noisy bathymetry for these two). Point-to-point ICP is left as it is: Open3D's test already ends it early, and the
# chunks would only make it slower. Agreement with the faithful run, measured on a sample of
# these pairs: docs/decisions/stall-test.md.
survey:
  name: dotson-sim-paper-classical-fast

methods:
  icp_p2plane: {params: {stall_iterations: 25, stall_window_chunks: 4}}
  gicp: {params: {stall_iterations: 25, stall_window_chunks: 4}}
