# The whole benchmark on a real survey line: an R2Sonic 2026 (400 kHz) line logged by
# QINSy in San Francisco Bay (../shared/real-mbes/R2Sonic2026_150708_0001.xtf: 923 pings x
# 256 beams, 8-12 m deep, a ~40 m wide swath, ~32 m along the line in 48 s).
#   snakemake --cores 2 --configfile config/real-r2sonic.yaml
#
# DotsonEast's numbers are for a ~350 m wide swath 100 m below an AUV; this line is ~10x
# smaller (`mbesreg info` on its cube suggests 0.11: a median swath of 38.6 m over 350 m);
# protocol.length_scale 0.1 makes every length of the protocol and of the classical methods
# a tenth of the paper's (voxel 0.1 m, crop perturbation +-4 m, recall RTE < 1 m, the
# authors' 1.5 m correspondence distance 0.15 m, ...; mbesreg.length_scale). Angles and
# counts stay as in the paper: 100-ping submaps every 20 pings, yaw U[0, 10) deg.
# The line is cut by ping ranges into a test, a val and a train block, each at least one
# submap (100 pings) from the next, so no submap of one split shares a ping with another's:
# test pings [0, 300) (11 submaps, 9 pairs a level, 45 in all), val [400, 580) (5 submaps),
# train [680, 923) (8 submaps). Every method of the default benchmark runs on the test
# block; the learned ones with the zoo's models, trained on simulated glacial pairs at the
# paper's scale: the runner divides their clouds by the scale and multiplies the predicted
# translation back.
# The path of the real-data folder is relative to the repository root (the working
# directory of the workflow); change it where your copy lives.
survey:
  name: r2sonic-sfbay
  source: files
  format: xtf
  files: ["../shared/real-mbes/R2Sonic2026_150708_0001.xtf"]
  ping_splits: {test: [0, 300], val: [400, 580], train: [680, 923]}
  # the terrain name every pair carries (pairs.parquet's terrain column)
  terrain: sfbay

protocol:
  length_scale: 0.1

submaps:
  pings_per_submap: 100
  ping_step: 20

pairs:
  overlaps: [0.2, 0.4, 0.6, 0.8, 1.0]
  seed: 0
  crop_keep: 0.7
  # 256 beams x 100 pings at 0.1 m voxels: more points per cloud than the paper's 7000
  num_points: 10000
  rot_max_z_deg: 10.0

benchmark:
  splits: [test]
  shard_size: 20
  pair_timeout_s: 300

figures:
  example_pair: {split: test, overlap: 0.6, index: 4}
  tsne_points: 1500

# The methods of the default benchmark (config/config.yaml). The classical ones as this
# line has always run them (no stall stop); their lengths follow protocol.length_scale.
# gicp_small keeps two stopping tolerances at the paper's size, as this line's benchmark has
# always run it (the derived 1e-5 m and 0.005 m would stop it later).
methods:
  "null": {adapter: "null"}
  gt: {adapter: gt}
  icp_p2p: {adapter: icp, params: {estimation: point_to_point}}
  icp_p2plane: {adapter: icp, params: {estimation: point_to_plane}}
  gicp: {adapter: gicp}
  gicp_small:
    adapter: gicp_small
    params: {translation_epsilon_m: 0.0001, stall_window_translation_m: 0.05}
  fpfh: {adapter: fpfh}
  fpfh_4dof: {adapter: fpfh_4dof}
  # Learned: the model zoo's `cpu` models (models/README.md), trained on a simulated glacial
  # survey at the paper's scale (lengths below are at that scale: the runner shows each
  # model the clouds divided by protocol.length_scale); checked by sha256 and architecture.
  # FCGF: ResUNetBN2C features at 2 m voxels + Open3D RANSAC (n = 4, 50k iterations).
  # fcgf_4dof: the same features + fpfh_4dof's yaw + translation RANSAC. DGR: FCGF's features
  # (frozen) + a 6-D inlier classifier + weighted Procrustes (safeguard RANSAC capped at 80k
  # iterations), ICP refinement.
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
  # Fine-tuned on this line: the zoo's models trained on for at most 15 minutes each on the
  # train block's pairs (drawn afresh every epoch, divided by the length scale), the model
  # chosen on the val block's (the zoo's own weights stay where no epoch beats them there).
  # Learning rates a third (HeightNet) and a tenth (FCGF's OneCycle peak) of the zoo's.
  heightnet_ft:
    adapter: heightnet
    train: {profile: cpu, epochs: 30, lr: 0.0003}
    init_weights: models/heightnet-cpu.pt
    init_weights_sha256: 5b72b6763443c73e90c8ddbdf744f080c4eef65fd0bcb4ed804672bcec19cf65
    max_minutes: 15
  fcgf_4dof_ft:
    adapter: fcgf
    params: {ransac_method: 4dof}
    train: {profile: cpu, epochs: 30, lr: 0.001}
    init_weights: models/fcgf-cpu.pt
    init_weights_sha256: 62841851837a32c347649dba90fab8cdbb35bd0781823247004e78337a023e5b
    max_minutes: 15
