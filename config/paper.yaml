# The mission's scale: DotsonEast's split sizes (the authors' code: train 145,341, test
# 19,009, val 24,218 pings -> 7263 / 946 / 1206 submaps; the paper's table says 188,844
# pings in all, 276 more than the code's 188,568, unexplained), every method with the
# paper's settings and the learned methods at full size (`full` profiles: 8.75 M-parameter
# FCGF trained 100 epochs, the 236 M-parameter hypercube DGR 20 epochs), which needs a GPU
# (benchmark.device: auto picks CUDA when present; see docs/performance.md for the CPU costs).
#   snakemake --cores 16 --configfile config/paper.yaml          (or a cluster profile)
# Simulation alone writes ~188k pings (~66 M NaviEdit rows, gzip) in roughly 20 minutes;
# the classical methods take hours on 2 cores (docs/performance.md: paper scale).
survey:
  name: dotson-sim-paper
  source: simulator

simulator:
  seed: 0
  blocks:
    # a large lawnmower (33 lines of 3 km), then the test box and the val section, apart
    train: {n_pings: 145341, origin_m: [0.0, 0.0], heading_deg: 90.0, line_length_m: 3000.0,
            line_spacing_m: 300.0}
    test: {n_pings: 19009, origin_m: [4000.0, 0.0], heading_deg: 90.0, line_length_m: 2000.0,
           line_spacing_m: 300.0}
    val: {n_pings: 24218, origin_m: [7000.0, 0.0], heading_deg: 90.0, line_length_m: 2000.0,
          line_spacing_m: 300.0}

pairs:
  overlaps: [0.2, 0.4, 0.6, 0.8, 1.0]

benchmark:
  splits: [test]
  shard_size: 20
  pair_timeout_s: 300
  device: auto

training:
  # the paper's 29,046 training pairs: levels 0.4-1.0 of the train split
  overlaps: [0.4, 0.6, 0.8, 1.0]
  validation_overlaps: [0.4, 0.6, 0.8, 1.0]

methods:
  "null": {adapter: "null"}
  gt: {adapter: gt}
  icp_p2p: {adapter: icp, params: {estimation: point_to_point}}
  icp_p2plane: {adapter: icp, params: {estimation: point_to_plane}}
  gicp: {adapter: gicp}
  gicp_small: {adapter: gicp_small}
  fpfh: {adapter: fpfh}
  fpfh_4dof: {adapter: fpfh_4dof}
  # Two-stage (adapter two_stage): fpfh_4dof's estimate refined by gicp_small (each stage
  # names a configured method above, whose params apply).
  fpfh_4dof_gicp: {adapter: two_stage, params: {coarse: fpfh_4dof, fine: gicp_small}}
  fcgf: {adapter: fcgf, train: {profile: full}}
  dgr: {adapter: dgr, features_from: fcgf, train: {profile: full}}
  predator: {adapter: predator, train: {profile: full}}
  bathynn: {adapter: bathynn, train: {profile: full}}
  heightnet: {adapter: heightnet, train: {profile: full}}
