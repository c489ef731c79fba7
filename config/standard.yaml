# The standard benchmark: every seafloor preset and a real surveyed surface, at least 30
# test pairs per level per seafloor, the paper's methods and ours, the model zoo's models
# as they are (trained on a glacial survey: on the other seafloors this measures how they
# generalise). 960 test pairs; docs/results.md reports its run (time, intervals, paired
# tests, per seafloor and pooled).
#   snakemake --cores 2 --configfile config/standard.yaml
# The `bag` block reads the NAVO BAG of ../shared/real-mbes (simulator.bag_path); without
# that file the workflow stops at parse time with a message naming it. Keys not given here
# take the schema's defaults (the protocol's numbers), as in config/config.yaml.
survey:
  name: standard-sim
  source: simulator

simulator:
  seed: 0
  terrain: glacial
  bag_path: ../shared/real-mbes/NAVO_JD211_2m_UTM.bag
  # One straight 700 m line per seafloor, 760 pings -> 34 submaps -> 34 + 33 + 32 + 31 + 30
  # = 160 test pairs over the five levels; headings alternate east and north, the blocks
  # lie 1 to 5 km apart (the procedural seafloors are functions of place: each block sees
  # its own stretch). No train or val blocks: nothing is trained here.
  blocks:
    test-glacial: {n_pings: 760, origin_m: [0.0, 0.0], heading_deg: 90.0,
                   line_length_m: 700.0, terrain: glacial}
    test-sediment_plain: {n_pings: 760, origin_m: [2000.0, 0.0], heading_deg: 0.0,
                          line_length_m: 700.0, terrain: sediment_plain}
    test-sand_waves: {n_pings: 760, origin_m: [4000.0, 0.0], heading_deg: 90.0,
                      line_length_m: 700.0, terrain: sand_waves}
    test-rocky: {n_pings: 760, origin_m: [0.0, 2000.0], heading_deg: 0.0,
                 line_length_m: 700.0, terrain: rocky}
    test-canyon: {n_pings: 760, origin_m: [2000.0, 2000.0], heading_deg: 90.0,
                  line_length_m: 700.0, terrain: canyon}
    # the BAG's cell [0, 0] is the local origin; this line lies inside its data (a flat
    # bay, 51-53 m deep), the vehicle 45 m above it (a 156 m swath)
    test-bag: {n_pings: 760, origin_m: [700.0, 1500.0], heading_deg: 90.0,
               line_length_m: 700.0, terrain: bag, vehicle: {altitude_m: 45.0}}

benchmark:
  splits: [test]
  # 6 prediction jobs per method: each job starts its worker (Open3D, torch, the model)
  # once, so few large shards cost less; 6 still keep 2 cores busy
  shard_size: 160
  pair_timeout_s: 120

figures:
  example_pair: {split: test, overlap: 0.6, index: 7}

# The methods and parameters of config/config.yaml (its comments explain them), with one
# two-stage method: GICP after the 4-DoF coarse stage with the best recall (Predator's).
# The others (on FPFH, FCGF, DGR, BathyNN) change their coarse stage's recall little in the
# default run and cost ~0.6 CPU-s a pair each; add them here to measure them.
methods:
  "null": {adapter: "null"}
  gt: {adapter: gt}
  icp_p2p: {adapter: icp, params: {estimation: point_to_point}}
  icp_p2plane: {adapter: icp, params: {estimation: point_to_plane, stall_iterations: 25}}
  gicp: {adapter: gicp, params: {stall_iterations: 25}}
  gicp_small: {adapter: gicp_small}
  fpfh: {adapter: fpfh}
  fpfh_4dof: {adapter: fpfh_4dof}
  fcgf:
    adapter: fcgf
    weights: models/fcgf-cpu.pt
    weights_sha256: 62841851837a32c347649dba90fab8cdbb35bd0781823247004e78337a023e5b
    profile: cpu
  fcgf_4dof:
    adapter: fcgf
    params: {ransac_method: 4dof}
    weights: models/fcgf-cpu.pt
    weights_sha256: 62841851837a32c347649dba90fab8cdbb35bd0781823247004e78337a023e5b
    profile: cpu
  dgr:
    adapter: dgr
    weights: models/dgr-cpu.pt
    weights_sha256: 62a8dc56620847fdf78f8cfa178679193853f30073e0e6f6c0ad7708875df284
    profile: cpu
  predator:
    adapter: predator
    weights: models/predator-cpu.pt
    weights_sha256: 57c60131d350779d82ca0596e7d61e2c25651b5fc8c69d2df413edf41cbfe51e
    profile: cpu
  predator_4dof:
    adapter: predator
    params: {ransac_method: 4dof}
    weights: models/predator-cpu.pt
    weights_sha256: 57c60131d350779d82ca0596e7d61e2c25651b5fc8c69d2df413edf41cbfe51e
    profile: cpu
  bathynn:
    adapter: bathynn
    weights: models/bathynn-cpu.pt
    weights_sha256: 53dd71fc8003907ee70ad197c6943e7763a9785fa228efdee21fbd4332f0505c
    profile: cpu
  bathynn_4dof:
    adapter: bathynn
    params: {keypoint_threshold: null, ransac_method: 4dof}
    weights: models/bathynn-cpu.pt
    weights_sha256: 53dd71fc8003907ee70ad197c6943e7763a9785fa228efdee21fbd4332f0505c
    profile: cpu
  heightnet:
    adapter: heightnet
    weights: models/heightnet-cpu.pt
    weights_sha256: 5b72b6763443c73e90c8ddbdf744f080c4eef65fd0bcb4ed804672bcec19cf65
    profile: cpu
  predator_4dof_gicp: {adapter: two_stage, params: {coarse: predator_4dof, fine: gicp_small}}
