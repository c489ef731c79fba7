# The default pipeline at a size that runs end to end in under 3 minutes on 2 cores:
# the tests and CI use it. Same stages, same protocol numbers for pairs and metrics; fewer
# pings and fewer iterations for the slowest methods (marked below). Keys not given here
# take the schema's defaults, which are the protocol's numbers.
#   snakemake --cores 2 --configfile config/tiny.yaml
survey:
  name: tiny-sim
  source: simulator

simulator:
  seed: 0
  blocks:
    # 200 pings -> 6 submaps -> 2 + 4 + 6 = 12 test pairs over the three levels
    test: {n_pings: 200, origin_m: [0.0, 0.0], heading_deg: 90.0, line_length_m: 600.0}
    # 240 pings -> 8 submaps -> 26 training pairs per epoch (levels 0.4-1.0, drawn afresh)
    train: {n_pings: 240, origin_m: [0.0, 1000.0], heading_deg: 90.0, line_length_m: 600.0}
    # 160 pings -> 4 submaps -> 10 validation pairs
    val: {n_pings: 160, origin_m: [800.0, 1000.0], heading_deg: 90.0, line_length_m: 600.0}

pairs:
  # three of the five levels, r = 0.2, 0.6, 1.0 (10, 30 and 50 % effective overlap), to
  # stay well under 3 minutes; the default config runs all five
  overlaps: [0.2, 0.6, 1.0]

benchmark:
  splits: [test]
  shard_size: 10
  pair_timeout_s: 120

figures:
  example_pair: {split: test, overlap: 0.6, index: 1}
  tsne_points: 400

methods:
  "null": {adapter: "null"}
  gt: {adapter: gt}
  # 100 iterations instead of the authors' 2000 (Open3D's ICP/GICP on noisy bathymetry
  # rarely meets its relative-change test, so it runs them all): speed only
  icp_p2p: {adapter: icp, params: {estimation: point_to_point, max_iterations: 100}}
  icp_p2plane: {adapter: icp, params: {estimation: point_to_plane, max_iterations: 100}}
  gicp: {adapter: gicp, params: {max_iterations: 100}}
  gicp_small: {adapter: gicp_small, params: {max_iterations: 100}}
  # 5,000 RANSAC iterations instead of 50,000: speed only
  fpfh: {adapter: fpfh, params: {ransac_iterations: 5000}}
  fpfh_4dof: {adapter: fpfh_4dof}
  # two_stage with a learned coarse stage (the fcgf below) and gicp_small as the fine one
  fcgf_gicp: {adapter: two_stage, params: {coarse: fcgf, fine: gicp_small}}
  # the tiny training profiles, one epoch (the default config uses the model zoo, models/)
  fcgf: {adapter: fcgf, train: {profile: tiny, epochs: 1}, params: {ransac_iterations: 5000}}
  # 5,000 safeguard RANSAC iterations instead of 80,000: speed only
  dgr: {adapter: dgr, features_from: fcgf, train: {profile: tiny, epochs: 1},
        params: {safeguard_iterations: 5000}}
  predator: {adapter: predator, train: {profile: tiny, epochs: 1},
             params: {ransac_iterations: 5000}}
  bathynn: {adapter: bathynn, train: {profile: tiny, epochs: 1},
            params: {ransac_iterations: 5000}}
  heightnet: {adapter: heightnet, train: {profile: tiny, epochs: 1}}
