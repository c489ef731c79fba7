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
# counts stay as in the paper: 100-ping submaps every 20 pings, yaw U[0, 10) deg. The line
# is one split (test).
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
  example_pair: {split: test, overlap: 0.6, index: 10}
  tsne_points: 1500

# The classical methods; their lengths follow protocol.length_scale. gicp_small keeps two
# stopping tolerances at the paper's size, as this line's benchmark has always run it (the
# derived 1e-5 m and 0.005 m would stop it later).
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
