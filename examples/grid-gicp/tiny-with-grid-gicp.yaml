# Adds the example method to the tiny benchmark (merged over config/tiny.yaml):
#   pip install -e examples/grid-gicp
#   snakemake --cores 2 --configfile config/tiny.yaml examples/grid-gicp/tiny-with-grid-gicp.yaml
methods:
  # the entry point's name; "grid_gicp" or "grid_gicp:register" (module paths) work too
  grid_gicp: {adapter: grid_gicp, params: {gicp_iterations: 100}}
