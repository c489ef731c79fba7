# Fine-tuning on a real surveyed surface: the NAVO BAG of ../shared/real-mbes (a flat bay,
# 51-53 m deep), surveyed by three simulated lines inside its data, a train, a val and a
# test block (the test line is the standard benchmark's `test-bag` line: same place,
# heading, length and altitude; its pairs are drawn anew, as this test split holds only
# it). The zoo's HeightNet and FCGF (4-DoF RANSAC) beside the same models fine-tuned on the
# train line for at most 15 minutes each, on the same test pairs.
#   snakemake --cores 2 --configfile config/bag-ft.yaml
# Without the BAG file the workflow stops at parse time with a message naming it.
survey:
  name: bag-ft-sim
  source: simulator

simulator:
  seed: 0
  terrain: bag
  bag_path: ../shared/real-mbes/NAVO_JD211_2m_UTM.bag
  # the BAG's cell [0, 0] is the local origin; the lines run east, 600 to 700 m apart
  # (the swath is 156 m at 45 m altitude), each inside the grid's data
  blocks:
    train-bag: {n_pings: 760, origin_m: [1100.0, 2200.0], heading_deg: 90.0,
                line_length_m: 700.0, terrain: bag, vehicle: {altitude_m: 45.0}}
    val-bag: {n_pings: 400, origin_m: [1000.0, 900.0], heading_deg: 90.0,
              line_length_m: 700.0, terrain: bag, vehicle: {altitude_m: 45.0}}
    test-bag: {n_pings: 760, origin_m: [700.0, 1500.0], heading_deg: 90.0,
               line_length_m: 700.0, terrain: bag, vehicle: {altitude_m: 45.0}}

benchmark:
  splits: [test]
  shard_size: 160
  pair_timeout_s: 120

figures:
  example_pair: {split: test, overlap: 0.6, index: 7}

methods:
  "null": {adapter: "null"}
  gt: {adapter: gt}
  gicp_small: {adapter: gicp_small}
  fcgf_4dof:
    adapter: fcgf
    params: {ransac_method: 4dof}
    weights: models/fcgf-cpu.pt
    weights_sha256: 62841851837a32c347649dba90fab8cdbb35bd0781823247004e78337a023e5b
    profile: cpu
  heightnet:
    adapter: heightnet
    weights: models/heightnet-cpu.pt
    weights_sha256: 5b72b6763443c73e90c8ddbdf744f080c4eef65fd0bcb4ed804672bcec19cf65
    profile: cpu
  # the zoo's models trained on for at most 15 minutes on the train line's pairs (drawn
  # afresh every epoch), chosen on the val line's; learning rates a third (HeightNet) and a
  # tenth (FCGF's OneCycle peak) of the zoo's recipe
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
