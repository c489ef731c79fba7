# mbesreg CPU training recipe: simulates a training survey and trains the learned methods'
# `cpu` profiles from scratch on 2 CPU cores (the model zoo in models/ was made with it).
#
#   make models        (= snakemake --cores 2 --configfile config/train-cpu.yaml models,
#                       then `mbesreg zoo update` copies the checkpoints into models/ and
#                       says how close they come to the shipped files)
#
# The survey is the default one's simulator with a larger train block (more terrain to learn
# from; simulation is cheap); models are trained on its train split only (pairs drawn afresh
# every epoch from the submaps, training.augment: fresh) and selected on its val split.
# Every key is validated against src/mbesreg/config.schema.yaml; config/README.md
# explains each section.

# --- the survey ----------------------------------------------------------------------------
survey:
  # Name of the survey: results go to results/<name>/...
  name: train-cpu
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
# seafloor at ~850 m depth, an EM2040-like 400-beam, 120-degree sonar at 2.5 Hz. Three blocks
# kept physically apart (as in the paper), surveyed in the order train, test, val. The
# submap count of a block is ceil((n_pings - 99) / 20).
simulator:
  # Everything random in the simulation derives from this seed.
  seed: 0
  # procedural (the built-in seafloor) or bag (a real gridded surface: bag_path).
  terrain: procedural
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
    # 3000 pings (two 1200 m lines) -> 146 submaps -> 574 training pairs per epoch over the
    # levels 0.4-1.0, drawn afresh every epoch. Kept south of y = 500 m: the test and val
    # blocks below lie where the default survey's do.
    train: {n_pings: 3000, origin_m: [0.0, 0.0], heading_deg: 90.0, line_length_m: 1200.0,
            line_spacing_m: 250.0}
    test: {n_pings: 280, origin_m: [0.0, 1500.0], heading_deg: 90.0, line_length_m: 600.0,
           line_spacing_m: 250.0}
    # 200 pings -> 6 submaps -> 18 validation pairs (model selection)
    val: {n_pings: 200, origin_m: [1200.0, 1500.0], heading_deg: 90.0, line_length_m: 600.0,
          line_spacing_m: 250.0}
  # Seafloor, vehicle and sonar parameters: see config/README.md (defaults in the schema).
  procedural: {}
  vehicle: {}
  sonar: {}

# --- submaps (protocol section 2) ------------------------------------------------------------
submaps:
  # All beams of 100 consecutive pings, a new submap every 20 pings, voxelised at 1 m.
  pings_per_submap: 100
  ping_step: 20
  voxel_size_m: 1.0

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
  # Source perturbation: yaw U[0, 10) deg, translation U[-40, 40] x U[-40, 40] x U[-2, 2] m.
  rot_max_z_deg: 10.0
  trans_max_m: [40.0, 40.0, 2.0]
  # Jitter on both clouds: Gaussian sigma per axis (m), clipped.
  jitter_sigma_m: [0.5, 0.5, 0.2]
  jitter_clip_m: [2.5, 2.5, 1.0]

# --- running the methods ---------------------------------------------------------------------
benchmark:
  # Splits the methods are evaluated on.
  splits: [test]
  # Pairs per prediction job (jobs run in parallel over --cores).
  shard_size: 10
  # A pair running longer is stopped and recorded as "timeout".
  pair_timeout_s: 300
  # Learned methods: auto (CUDA when available), cpu or cuda.
  device: auto

# --- learned methods' training data -------------------------------------------------------
training:
  # New training pairs every epoch, drawn from the train split's submaps.
  augment: fresh
  # Training-pair levels. The paper's 29,046 training pairs are exactly levels 0.4-1.0;
  # add 0.2 for the authors' config (36,305 pairs).
  overlaps: [0.4, 0.6, 0.8, 1.0]
  validation_overlaps: [0.4, 0.6, 0.8, 1.0]

# --- metrics (protocol section 5) ------------------------------------------------------------
metrics:
  # Consistency grid cell size: twice the voxel size.
  resolution_m: 2.0

# --- figures ---------------------------------------------------------------------------------
figures:
  # The pair shown in the example-pair figure.
  example_pair: {split: test, overlap: 0.6, index: 4}
  # Points per cloud in the t-SNE panels, and the seed of that subset and of t-SNE.
  tsne_points: 1500
  seed: 0

# --- methods -------------------------------------------------------------------------------
# The learned methods' `cpu` profiles (mbesreg.learned.train.TRAIN_DEFAULTS): the recipes
# measured in benchmarks/bench_learning.py, each trained within 30 minutes on 2 cores.
methods:
  fcgf: {adapter: fcgf, train: {profile: cpu}}
  dgr: {adapter: dgr, features_from: fcgf, train: {profile: cpu}}
  predator: {adapter: predator, train: {profile: cpu}}
  bathynn: {adapter: bathynn, train: {profile: cpu}}
  heightnet: {adapter: heightnet, train: {profile: cpu}}
