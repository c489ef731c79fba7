# The whole benchmark on a real survey line: an R2Sonic 2026 (400 kHz) line logged by
# QINSy in San Francisco Bay (../shared/real-mbes/R2Sonic2026_150708_0001.xtf: 923 pings x
# 256 beams, 8-12 m deep, a ~40 m wide swath, ~32 m along the line in 48 s).
#   snakemake --cores 2 --configfile config/real-r2sonic.yaml
#
# DotsonEast's numbers are for a ~350 m wide swath 100 m below an AUV; this line is ~10x
# smaller, so every length of the protocol is scaled by 0.1 (voxel 0.1 m instead of 1 m,
# and with it the crop's perturbation, the jitter, the metric thresholds and each method's
# radii and distances). Angles and counts stay as in the paper: 100-ping submaps every 20
# pings, 7000 points per cloud, yaw U[0, 10) deg. The line is one split (test).
# The path of the real-data folder is relative to the repository root (the working
# directory of the workflow); change it where your copy lives.
survey:
  name: r2sonic-sfbay
  source: files
  format: xtf
  files: ["../shared/real-mbes/R2Sonic2026_150708_0001.xtf"]
  splits: {test: "*"}
  # the terrain name every pair carries (pairs.parquet's terrain column)
  terrain: sfbay

submaps:
  pings_per_submap: 100
  ping_step: 20
  # 256 beams over ~40 m (~0.16 m apart), ~3.5 cm between pings: 0.1 m voxels
  voxel_size_m: 0.1

pairs:
  overlaps: [0.2, 0.4, 0.6, 0.8, 1.0]
  seed: 0
  crop_keep: 0.7
  num_points: 10000
  rot_max_z_deg: 10.0
  # 0.1 x the paper's +-40 m, +-40 m, +-2 m
  trans_max_m: [4.0, 4.0, 0.2]
  # 0.1 x the paper's jitter
  jitter_sigma_m: [0.05, 0.05, 0.02]
  jitter_clip_m: [0.25, 0.25, 0.1]
  # 0.1 x the default 2 m cells and 2 m smoothing of the registrability's height map
  registrability_cell_m: 0.2
  registrability_smoothing_m: 0.2

benchmark:
  splits: [test]
  shard_size: 20
  pair_timeout_s: 300

metrics:
  # twice the voxel size, as in the paper
  resolution_m: 0.2
  # recall RTE < 1 m, IR/FMR at 0.2 m (sweep 0-1 m): the paper's thresholds x 0.1
  distance_scale: 0.1

figures:
  example_pair: {split: test, overlap: 0.6, index: 10}
  tsne_points: 1500

# The classical methods with every length x 0.1 (the authors' 1.5 m -> 0.15 m, ...).
methods:
  "null": {adapter: "null"}
  gt: {adapter: gt}
  icp_p2p:
    adapter: icp
    params: {estimation: point_to_point, max_correspondence_distance_m: 0.15}
  icp_p2plane:
    adapter: icp
    params: {estimation: point_to_plane, max_correspondence_distance_m: 0.15,
             normal_radius_m: 0.3}
  gicp: {adapter: gicp, params: {max_correspondence_distance_m: 0.15}}
  gicp_small:
    adapter: gicp_small
    params: {max_correspondence_distance_m: 0.15, stall_translation_m: 0.001}
  fpfh:
    adapter: fpfh
    params: {normal_radius_m: 0.3, feature_radius_m: 0.7, max_correspondence_distance_m: 0.15,
             distance_checker_m: 0.15}
  fpfh_4dof:
    adapter: fpfh_4dof
    params: {normal_radius_m: 0.3, feature_radius_m: 0.7, inlier_distance_m: 0.15,
             checker_horizontal_m: 0.15, checker_vertical_m: 0.05, min_separation_m: 0.5,
             inlier_cell_m: 0.3}
