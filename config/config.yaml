# mbesreg default benchmark: the built-in simulated survey, every method, every metric.
#
# `snakemake --cores 2` (or `make benchmark`) runs it end to end in about 10 minutes on
# 2 cores. Every key is validated against src/mbesreg/config.schema.yaml when the
# workflow is parsed (unknown or misspelt keys are errors); keys left out take the schema's
# defaults, which are the protocol's numbers (docs/protocol.md). config/README.md
# explains each section; config/tiny.yaml is the same pipeline, smaller, for tests and CI.

# --- the survey ----------------------------------------------------------------------------
survey:
  # Name of the survey: results go to results/<name>/...
  name: dotson-sim
  # simulator: the built-in AUV survey below; files: your own raw files (survey.files).
  source: simulator
  # Reader of survey.files when source is files: auto, xyz, npy, gsf, xtf or all.
  format: xyz
  # Raw files or glob patterns (source: files), concatenated in file-name order.
  files: []
  # Split of each raw file (source: files): "*" or inclusive file-id ranges, e.g. the
  # DotsonEast split {train: [[12, 76]], test: [[77, 84]], val: [[85, 95]]}.
  splits: {}
  # EPSG code of the soundings when the format does not record it (XYZ, npy).
  epsg: null
  # Beams per ping (null: what the reader reports) and the sonar's name for the cube.
  n_beams: null
  sonar: null

# --- the survey simulator (survey.source: simulator) ----------------------------------------
# A stand-in for the DotsonEast mission: a Hugin-like AUV at 2 m/s, 100 m above a glacial
# seafloor at ~850 m depth, an EM2040-like 400-beam, 120-degree sonar at 2.5 Hz. Blocks kept
# physically apart (as in the paper), surveyed in the order train, test, val; a block is
# named after its split or <split>-<label>, so a split may hold several (in name order).
# The submap count of a block is ceil((n_pings - 99) / 20); pairs never join two blocks.
simulator:
  # Everything random in the simulation derives from this seed.
  seed: 0
  # The seafloor of every block without its own `terrain`: a preset (glacial,
  # sediment_plain, sand_waves, rocky, canyon: config/README.md) or bag (a real gridded
  # surface: bag_path). `procedural` is glacial's older name.
  terrain: glacial
  bag_path: null
  # Local survey coordinates are offset by this origin into the projected CRS (UTM 12S,
  # where the Dotson ice shelf lies).
  origin_easting_m: 460000.0
  origin_northing_m: 1770000.0
  epsg: 32712
  # Time of the first ping (UTC) and the number of the first raw file.
  start_time: "2022-01-20T04:54:51Z"
  first_file_id: 12
  # Write the NaviEdit exports gzip-compressed.
  gzip: true
  blocks:
    # 700 pings -> 31 submaps -> 118 training pairs (levels 0.4-1.0)
    train: {n_pings: 700, origin_m: [0.0, 0.0], heading_deg: 90.0, line_length_m: 400.0,
            line_spacing_m: 250.0}
    # The test split: two 160 m stretches of two lines, one heading east, one heading north
    # 500 m away, each 200 pings -> 6 submaps -> 20 pairs; 40 test pairs over the five
    # levels (4, 6, 8, 10, 12), none across the two blocks.
    test: {n_pings: 200, origin_m: [0.0, 1500.0], heading_deg: 90.0, line_length_m: 600.0,
           line_spacing_m: 250.0}
    test-north: {n_pings: 200, origin_m: [700.0, 1000.0], heading_deg: 0.0,
                 line_length_m: 600.0, line_spacing_m: 250.0, transit_s: 300.0}
    # 200 pings -> 6 submaps -> 18 validation pairs (model selection of learned methods).
    # transit_s 252.4 keeps its first ping at start_time + 1591.2 s, where a single 280-ping
    # test block put it: its pings (times, attitude, soundings) stay the same.
    val: {n_pings: 200, origin_m: [1200.0, 1500.0], heading_deg: 90.0, line_length_m: 600.0,
          line_spacing_m: 250.0, transit_s: 252.4}
  # Seafloor presets' parameters (procedural: the glacial preset's), vehicle and sonar
  # parameters: see config/README.md (defaults in the schema).
  procedural: {}
  sediment_plain: {}
  sand_waves: {}
  rocky: {}
  canyon: {}
  vehicle: {}
  sonar: {}

# --- protocol: the survey's size ---------------------------------------------------------
protocol:
  # The survey's size relative to DotsonEast's (1: an AUV ~100 m up, a ~350 m swath). The
  # protocol's lengths that a config leaves out (marked "x length_scale" below) and the
  # classical methods' *_m parameters are the paper's times it; learned methods see the
  # clouds divided by it (mbesreg.length_scale). `mbesreg info CUBE` suggests it for a
  # survey: the median swath width over 350 m.
  length_scale: 1.0

# --- submaps (protocol section 2) ------------------------------------------------------------
submaps:
  # All beams of 100 consecutive pings, a new submap every 20 pings, voxelised at 1 m
  # (voxel_size_m, x length_scale).
  pings_per_submap: 100
  ping_step: 20

# --- pairs (protocol section 3) --------------------------------------------------------------
pairs:
  # Pair-overlap ratios r; the index step is round(5 (1 - r)); effective overlap 0.5 r.
  overlaps: [0.2, 0.4, 0.6, 0.8, 1.0]
  # Seed of every pair's random streams (crop, transform, resampling, jitter, shuffle).
  seed: 0
  # Keep 70 % of each cloud; resample each to round(num_points * crop_keep) = 7000 points.
  crop_keep: 0.7
  num_points: 10000
  # Reject crop normals within arccos(forbidden_cos) = 25.8 deg of the along-track axis.
  forbidden_cos: 0.9
  enforce_forbidden_direction: true
  # Source perturbation: yaw U[0, 10) deg, translation U[-40, 40] x U[-40, 40] x U[-2, 2] m
  # (trans_max_m [40, 40, 2], x length_scale).
  rot_max_z_deg: 10.0
  # Jitter on both clouds: Gaussian sigma per axis, clipped (jitter_sigma_m [0.5, 0.5, 0.2],
  # jitter_clip_m [2.5, 2.5, 1.0], x length_scale).
  # Registrability of each pair (pairs.parquet, defined in docs/seafloors.md): from a height
  # map of 2 m cells over the true overlap, smoothed by a 2 m Gaussian
  # (registrability_cell_m, registrability_smoothing_m, x length_scale).

# --- running the methods ---------------------------------------------------------------------
benchmark:
  # Splits the methods are evaluated on.
  splits: [test]
  # Pairs per prediction job: the evaluated levels' pairs are laid end to end and cut every
  # shard_size pairs (jobs run in parallel over --cores). Each job starts a worker
  # process (and loads a learned model) once, so few large shards cost less; 20 gives
  # every method two jobs on the 40 default test pairs.
  shard_size: 20
  # A pair running longer is stopped and recorded as "timeout".
  pair_timeout_s: 300
  # Learned methods: auto (CUDA when available), cpu or cuda.
  device: auto

# --- learned methods' training data -------------------------------------------------------
training:
  # Training-pair levels. The paper's 29,046 training pairs are exactly levels 0.4-1.0;
  # add 0.2 for the authors' config (36,305 pairs).
  overlaps: [0.4, 0.6, 0.8, 1.0]
  validation_overlaps: [0.4, 0.6, 0.8, 1.0]

# --- metrics (protocol section 5) ------------------------------------------------------------
# Consistency grid cell size, twice the voxel size (resolution_m 2 m, x length_scale); the
# thresholds' scale (distance_scale 1, x length_scale): recall's RTE < 10 m, IR/FMR's 2 m.
metrics: {}

# --- figures ---------------------------------------------------------------------------------
figures:
  # The pair shown in the example-pair figure.
  example_pair: {split: test, overlap: 0.6, index: 7}
  # Points per cloud in the t-SNE panels, and the seed of that subset and of t-SNE.
  tsne_points: 1500
  seed: 0

# --- methods -------------------------------------------------------------------------------
# name -> adapter (a module of mbesreg.methods) and parameters overriding its defaults.
# The defaults are the authors' settings (protocol section 4); see config/README.md.
methods:
  # Baselines: no registration, and the ground truth.
  "null": {adapter: "null"}
  gt: {adapter: gt}
  # Open3D ICP from identity: 1.5 m, at most 2000 iterations (not in the paper; the
  # authors' code). Open3D GICP: 1.5 m, at most 2000 iterations, 20-NN, eps 1e-3. Unlike the
  # authors' single 2000-iteration call, this quick benchmark stops point-to-plane ICP and
  # GICP once 25 iterations move the estimate by less than 1 cm and 0.02 deg
  # (stall_iterations: 25; 3-8x less time in total here, recall unchanged on the measured
  # pairs: docs/performance.md; point-to-point ICP stops early on its own and would only
  # get slower). config/paper.yaml and config/paper-classical.yaml run them the authors'
  # way (stall_iterations: 0, the default).
  icp_p2p: {adapter: icp, params: {estimation: point_to_point}}
  icp_p2plane: {adapter: icp, params: {estimation: point_to_plane, stall_iterations: 25}}
  gicp: {adapter: gicp, params: {stall_iterations: 25}}
  # The same GICP through small_gicp (faster).
  gicp_small: {adapter: gicp_small}
  # FPFH + Open3D RANSAC: 50k iterations, n = 3, no early stop, 1.5 m.
  fpfh: {adapter: fpfh}
  # FPFH correspondences + a 4-DoF RANSAC (yaw + translation: roll and pitch come from the
  # INS), 2-point samples, early stop at 99.9 % confidence, refinement on the inliers.
  fpfh_4dof: {adapter: fpfh_4dof}
  # Learned, in plain PyTorch: the model zoo's `cpu` models (models/README.md), trained from
  # scratch on 2 CPU cores by config/train-cpu.yaml (`make models`) on another simulated
  # survey's train split; checked by sha256 and architecture when imported. FCGF:
  # ResUNetBN2C features at 2 m voxels + Open3D RANSAC (n = 4, 50k iterations, the paper's).
  # fcgf_4dof: the same features + fpfh_4dof's yaw + translation RANSAC. DGR: FCGF's features
  # (frozen) + a 6-D inlier classifier + weighted Procrustes (safeguard RANSAC capped at 80k
  # iterations), ICP refinement. To train here instead, replace weights/weights_sha256/profile
  # by `train: {profile: cpu}` (dgr also needs `features_from: fcgf`).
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
  # Predator: KPConv features + overlap x saliency sampling of 5000 points + Open3D RANSAC
  # (n = 4, 50k iterations, the fork's); predator_4dof: the same descriptors + fpfh_4dof's
  # RANSAC. BathyNN: PointNet++ features, detector keypoints scoring above 0.7 + Open3D
  # RANSAC (n = 3, the fork's); bathynn_4dof: the top 30 % of the candidates by score
  # (keypoint_threshold null: upstream's rule; this model's scores rarely reach 0.7) +
  # fpfh_4dof's RANSAC.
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
  # HeightNet (ours, not in the paper): plane-removed 2 m height maps, a 2-D U-Net's cell
  # descriptors, mutual-NN cell matches + 4-DoF RANSAC (6 hypotheses verified on the heights),
  # then gicp_small from the coarse estimate (fine: none for the coarse stage alone).
  heightnet:
    adapter: heightnet
    weights: models/heightnet-cpu.pt
    weights_sha256: 5b72b6763443c73e90c8ddbdf744f080c4eef65fd0bcb4ed804672bcec19cf65
    profile: cpu
  # Two-stage (adapter two_stage): a coarse method's estimate refined by a fine one, each
  # stage a method configured above (its params, weights and profile apply); the coarse
  # stage is that method's own predictions, read back (reuse_coarse), so only GICP runs
  # again; the coarse stage's matches are scored for IR/FMR. One per paper learned method,
  # and FPFH's; docs/decisions/two-stage-coarse-reuse.md compares them with their stages alone.
  fpfh_4dof_gicp: {adapter: two_stage, params: {coarse: fpfh_4dof, fine: gicp_small}}
  fcgf_4dof_gicp: {adapter: two_stage, params: {coarse: fcgf_4dof, fine: gicp_small}}
  dgr_gicp: {adapter: two_stage, params: {coarse: dgr, fine: gicp_small}}
  predator_4dof_gicp: {adapter: two_stage, params: {coarse: predator_4dof, fine: gicp_small}}
  bathynn_4dof_gicp: {adapter: two_stage, params: {coarse: bathynn_4dof, fine: gicp_small}}
