# The paper's test set at the mission's scale (test block of 19,009 pings -> 946 submaps ->
# 4720 pairs over the five levels) for the baselines and the classical methods only: no
# training, so the train and val blocks are token-sized (300 pings each). The paper-scale
# measurements of docs/performance.md ran this config (the test split through `null` and its
# metrics in 11 min on 2 cores, plus one 20-pair shard per classical method); the whole
# config takes hours on 2 cores (docs/performance.md, "Paper scale"), minutes on a cluster:
#   snakemake --cores 2 --configfile config/paper-classical.yaml
survey:
  name: dotson-sim-paper-classical
  source: simulator

simulator:
  seed: 0
  blocks:
    # the test box of config/paper.yaml; train and val only as large as the splits require
    train: {n_pings: 300, origin_m: [0.0, 0.0], heading_deg: 90.0, line_length_m: 3000.0,
            line_spacing_m: 300.0}
    test: {n_pings: 19009, origin_m: [4000.0, 0.0], heading_deg: 90.0, line_length_m: 2000.0,
           line_spacing_m: 300.0}
    val: {n_pings: 300, origin_m: [7000.0, 0.0], heading_deg: 90.0, line_length_m: 2000.0,
          line_spacing_m: 300.0}

pairs:
  overlaps: [0.2, 0.4, 0.6, 0.8, 1.0]

benchmark:
  splits: [test]
  shard_size: 20
  pair_timeout_s: 300
  device: auto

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
