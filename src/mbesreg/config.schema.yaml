$schema: "https://json-schema.org/draft/2020-12/schema"
title: mbesreg benchmark configuration
description: >
  Validated when the workflow is parsed (Snakefile -> workflow/rules/common.smk); defaults
  below are filled in. Unknown keys are errors everywhere (additionalProperties false).
  Method parameters are checked against each adapter's DEFAULTS by mbesreg.config.
type: object
additionalProperties: false
required: [survey]

$defs:
  vec2:
    type: array
    items: {type: number}
    minItems: 2
    maxItems: 2
  vec3:
    type: array
    items: {type: number, minimum: 0}
    minItems: 3
    maxItems: 3
  range2:
    type: array
    items: {type: number, minimum: 0}
    minItems: 2
    maxItems: 2
  split_name:
    type: string
    enum: [train, val, test]
  terrain:
    type: string
    enum: [glacial, procedural, sediment_plain, sand_waves, rocky, canyon, bag]
    description: >
      a seafloor preset (mbesreg.simulate.presets; procedural is glacial's older name) or
      bag (the real gridded surface of simulator.bag_path)
  block:
    type: object
    additionalProperties: false
    required: [n_pings]
    properties:
      n_pings: {type: integer, minimum: 0, description: "pings logged in this block"}
      origin_m: {$ref: "#/$defs/vec2", default: [0.0, 0.0], description: "local start of the first line (m)"}
      heading_deg: {type: number, default: 90.0, description: "heading of the first line (deg, clockwise from north)"}
      line_length_m: {type: number, exclusiveMinimum: 0, default: 600.0}
      line_spacing_m: {type: number, exclusiveMinimum: 0, default: 250.0}
      terrain:
        oneOf: [{$ref: "#/$defs/terrain"}, {type: "null"}]
        default: null
        description: this block's seafloor (null = simulator.terrain)
      transit_s:
        type: number
        minimum: 0
        default: 600.0
        description: >
          seconds from the previous block's last ping to this block's first (the first
          block starts at simulator.start_time)
      vehicle:
        type: object
        default: {}
        description: >
          overrides of simulator.vehicle for this block (its keys; e.g. altitude_m over a
          shallow surface)
  method:
    type: object
    additionalProperties: false
    required: [adapter]
    properties:
      adapter:
        type: string
        pattern: "^[A-Za-z_][A-Za-z0-9_]*([.][A-Za-z_][A-Za-z0-9_]*)*(:[A-Za-z_][A-Za-z0-9_]*)?$"
        description: >
          a built-in adapter ("null", gt, icp, gicp, gicp_small, fpfh, fpfh_4dof, fcgf, dgr,
          predator, bathynn, heightnet, external, two_stage), the name of an entry point in
          the group mbesreg.methods, or an importable module path (pkg.module or
          pkg.module:function)
          implementing the adapter API of mbesreg.methods.base (checked by mbesreg.config)
      params:
        type: object
        default: {}
        description: >
          overrides of the adapter's DEFAULTS (checked by mbesreg.config); two_stage takes
          coarse and fine (each a configured method's name, or an adapter name with
          coarse_params / fine_params) and on_coarse_failure (fine_from_identity or fail)
      train:
        type: object
        default: {}
        description: training parameters of a learned method (mbesreg.learned.train)
      weights:
        type: [string, "null"]
        default: null
        description: a checkpoint to use instead of training (ours or MinkowskiEngine's)
      weights_sha256:
        type: [string, "null"]
        default: null
        pattern: "^[0-9a-f]{64}$"
        description: required sha256 of `weights`
      init_weights:
        type: [string, "null"]
        default: null
        description: >
          a trained method's starting weights (a checkpoint of the same method, e.g. the
          zoo's): fine-tuning on this survey's train split (not for dgr)
      init_weights_sha256:
        type: [string, "null"]
        default: null
        pattern: "^[0-9a-f]{64}$"
        description: required sha256 of `init_weights`
      max_minutes:
        type: [number, "null"]
        default: null
        exclusiveMinimum: 0
        description: >
          a trained method's wall-time budget: training stops at the end of the first epoch
          after which another as long would pass it (the best validated epoch is kept)
      profile:
        type: [string, "null"]
        default: null
        enum: [tiny, cpu, full, null]
        description: >
          with `weights`: the architecture profile the file must hold (a mismatch is an
          error naming the file when it is imported)
      predictions:
        type: [string, "null"]
        default: null
        description: >
          adapter external: path pattern of the method's prediction files over {split} and
          {overlap} (e.g. preds/{split}/{overlap}.parquet; parquet in the predictions schema
          with pair_id and T_ref_src_pred, CSV with pair_id and t00 .. t33, or npz)
      format:
        type: string
        enum: [auto, authors]
        default: auto
        description: >
          adapter external: auto (by the file suffix: parquet, csv, npz) or authors (each
          predictions path is a folder of the authors' pairs_*_res.npz result files, matched
          to our pairs by patch index; survey.source dotson only; see mbesreg.authors)
      features_from:
        type: [string, "null"]
        default: null
        description: DGR only, the FCGF method whose trained features it uses

properties:
  survey:
    type: object
    additionalProperties: false
    required: [name]
    properties:
      name:
        type: string
        pattern: "^[A-Za-z0-9][A-Za-z0-9_-]*$"
        description: survey name, the {survey} in every results path
      source:
        type: string
        enum: [simulator, files, dotson]
        default: simulator
        description: >
          the built-in simulator, the user's own raw files, or the released DotsonEast
          patches (already submaps: the cube stage is skipped)
      format:
        type: string
        enum: [auto, xyz, npy, gsf, xtf, all]
        default: xyz
        description: reader of survey.files (auto = detect from content)
      files:
        type: array
        items: {type: string}
        default: []
        description: raw files or glob patterns (source files)
      splits:
        type: object
        additionalProperties: false
        default: {}
        description: split -> "*" (all files) or inclusive file-id ranges [[lo, hi], ...]
        patternProperties: {}
        properties:
          train: &splitspec
            oneOf:
              - {type: string, const: "*"}
              - type: array
                items:
                  type: array
                  items: {type: integer, minimum: 0}
                  minItems: 2
                  maxItems: 2
          val: *splitspec
          test: *splitspec
      ping_splits:
        type: object
        additionalProperties: false
        default: {}
        description: >
          split -> [first, end) range of the survey's pings (its files concatenated in name
          order, end exclusive), to cut one line into train / val / test blocks; given, it
          replaces the file-level splits (every file is read; pings outside the ranges
          belong to no split). Ranges of different splits lie at least one submap's length
          (submaps.pings_per_submap) apart
        properties:
          train: &pingrange
            type: array
            items: {type: integer, minimum: 0}
            minItems: 2
            maxItems: 2
          val: *pingrange
          test: *pingrange
      dotson_root:
        type: [string, "null"]
        default: null
        description: >
          source dotson: the released dataset's folder, holding
          {train,val,test}/patches-100pings-400beams-20pings_step-400beams_step/{i}.npz
      epsg:
        type: [integer, "null"]
        default: null
        description: EPSG code of the soundings' CRS when the format does not record it
      n_beams:
        type: [integer, "null"]
        minimum: 1
        default: null
        description: beams per ping (null = what the reader reports)
      sonar:
        type: [string, "null"]
        default: null
        description: sonar name recorded in the cube (null = what the reader reports)
      terrain:
        type: [string, "null"]
        pattern: "^[A-Za-z0-9][A-Za-z0-9_.-]*$"
        default: null
        description: >
          source files or dotson: the terrain name every pair of the survey carries (null =
          survey.name); the simulator names each block's terrain itself

  simulator:
    type: object
    additionalProperties: false
    default: {}
    properties:
      seed: {type: integer, minimum: 0, default: 0}
      terrain: {$ref: "#/$defs/terrain", default: glacial}
      bag_path: {type: [string, "null"], default: null, description: "BAG surface for terrain: bag"}
      origin_easting_m: {type: number, default: 460000.0}
      origin_northing_m: {type: number, default: 1770000.0}
      epsg: {type: integer, default: 32712}
      start_time: {type: string, default: "2022-01-20T04:54:51Z"}
      first_file_id: {type: integer, minimum: 0, maximum: 9999, default: 12}
      gzip: {type: boolean, default: true}
      chunk_pings: {type: integer, minimum: 1, default: 256}
      blocks:
        type: object
        additionalProperties: false
        default: {}
        description: >
          survey blocks, each named after its split or <split>-<label> (test-plain): a split
          may hold several, surveyed in name order, each over its own terrain
        properties:
          train: {$ref: "#/$defs/block"}
          test: {$ref: "#/$defs/block"}
          val: {$ref: "#/$defs/block"}
        patternProperties:
          "^(train|val|test)-[A-Za-z0-9_]+$": {$ref: "#/$defs/block"}
      procedural:
        type: object
        additionalProperties: false
        default: {}
        properties:
          resolution_m: {type: number, exclusiveMinimum: 0, default: 0.5}
          base_elevation_m: {type: number, default: -850.0}
          slope_percent: {type: number, minimum: 0, default: 6.0}
          slope_azimuth_deg: {type: number, default: 200.0}
          roughness_amplitude_m: {type: number, minimum: 0, default: 20.0}
          roughness_wavelength_max_m: {type: number, exclusiveMinimum: 0, default: 2000.0}
          roughness_wavelength_min_m: {type: number, exclusiveMinimum: 0, default: 2.0}
          roughness_hurst: {type: number, exclusiveMinimum: 0, maximum: 1.5, default: 0.7}
          msgl_amplitude_m: {type: number, minimum: 0, default: 4.0}
          msgl_wavelength_m: {type: number, exclusiveMinimum: 0, default: 180.0}
          msgl_azimuth_deg: {type: number, default: 35.0}
          ploughmarks_per_km2: {type: number, minimum: 0, default: 12.0}
          ploughmark_width_m: {$ref: "#/$defs/range2", default: [20.0, 70.0]}
          ploughmark_depth_m: {$ref: "#/$defs/range2", default: [2.0, 8.0]}
          escarpments_per_km2: {type: number, minimum: 0, default: 0.6}
          escarpment_height_m: {$ref: "#/$defs/range2", default: [4.0, 14.0]}
          mounds_per_km2: {type: number, minimum: 0, default: 60.0}
          mound_height_m: {$ref: "#/$defs/range2", default: [1.0, 4.0]}
          mound_radius_m: {$ref: "#/$defs/range2", default: [3.0, 12.0]}
          tile_size_m: {type: number, exclusiveMinimum: 0, default: 256.0}
      sediment_plain:
        type: object
        additionalProperties: false
        default: {}
        description: the sediment_plain preset (mbesreg.simulate.presets.SedimentPlainTerrain)
        properties:
          resolution_m: {type: number, exclusiveMinimum: 0, default: 0.5}
          base_elevation_m: {type: number, default: -850.0}
          slope_percent: {type: number, minimum: 0, default: 0.5}
          slope_azimuth_deg: {type: number, default: 200.0}
          roughness_amplitude_m: {type: number, minimum: 0, default: 3.0}
          roughness_wavelength_max_m: {type: number, exclusiveMinimum: 0, default: 2000.0}
          roughness_wavelength_min_m: {type: number, exclusiveMinimum: 0, default: 4.0}
          roughness_hurst: {type: number, exclusiveMinimum: 0, maximum: 1.5, default: 0.9}
          mounds_per_km2: {type: number, minimum: 0, default: 15.0}
          mound_height_m: {$ref: "#/$defs/range2", default: [0.3, 1.2]}
          mound_radius_m: {$ref: "#/$defs/range2", default: [4.0, 12.0]}
          tile_size_m: {type: number, exclusiveMinimum: 0, default: 256.0}
      sand_waves:
        type: object
        additionalProperties: false
        default: {}
        description: the sand_waves preset (mbesreg.simulate.presets.SandWavesTerrain)
        properties:
          resolution_m: {type: number, exclusiveMinimum: 0, default: 0.5}
          base_elevation_m: {type: number, default: -850.0}
          slope_percent: {type: number, minimum: 0, default: 0.5}
          slope_azimuth_deg: {type: number, default: 200.0}
          wavelength_m: {type: number, exclusiveMinimum: 0, default: 30.0, description: "crest spacing"}
          height_m: {type: number, minimum: 0, default: 1.5, description: "crest-to-trough height"}
          height_variation: {type: number, minimum: 0, default: 0.5}
          asymmetry: {type: number, minimum: 0, maximum: 0.95, default: 0.4}
          crest_azimuth_deg: {type: number, default: 150.0}
          crest_warp_m: {type: number, minimum: 0, default: 40.0}
          crest_warp_wavelength_m: {type: number, exclusiveMinimum: 0, default: 800.0}
          variation_wavelength_m: {type: number, exclusiveMinimum: 0, default: 400.0}
          roughness_amplitude_m: {type: number, minimum: 0, default: 1.0}
          roughness_wavelength_max_m: {type: number, exclusiveMinimum: 0, default: 2000.0}
          roughness_wavelength_min_m: {type: number, exclusiveMinimum: 0, default: 4.0}
          roughness_hurst: {type: number, exclusiveMinimum: 0, maximum: 1.5, default: 1.0}
          tile_size_m: {type: number, exclusiveMinimum: 0, default: 256.0}
      rocky:
        type: object
        additionalProperties: false
        default: {}
        description: the rocky preset (mbesreg.simulate.presets.RockyTerrain)
        properties:
          resolution_m: {type: number, exclusiveMinimum: 0, default: 0.5}
          base_elevation_m: {type: number, default: -850.0}
          slope_percent: {type: number, minimum: 0, default: 3.0}
          slope_azimuth_deg: {type: number, default: 200.0}
          roughness_amplitude_m: {type: number, minimum: 0, default: 14.0}
          roughness_wavelength_max_m: {type: number, exclusiveMinimum: 0, default: 1000.0}
          roughness_wavelength_min_m: {type: number, exclusiveMinimum: 0, default: 1.0}
          roughness_hurst: {type: number, exclusiveMinimum: 0, maximum: 1.5, default: 0.45}
          outcrop_amplitude_m: {type: number, minimum: 0, default: 6.0}
          outcrop_wavelength_m: {type: number, exclusiveMinimum: 0, default: 80.0}
          boulders_per_km2: {type: number, minimum: 0, default: 3000.0}
          boulder_height_m: {$ref: "#/$defs/range2", default: [0.5, 2.5]}
          boulder_radius_m: {$ref: "#/$defs/range2", default: [0.8, 3.0]}
          tile_size_m: {type: number, exclusiveMinimum: 0, default: 256.0}
      canyon:
        type: object
        additionalProperties: false
        default: {}
        description: the canyon preset (mbesreg.simulate.presets.CanyonTerrain)
        properties:
          resolution_m: {type: number, exclusiveMinimum: 0, default: 0.5}
          base_elevation_m: {type: number, default: -850.0}
          slope_percent: {type: number, minimum: 0, default: 12.0}
          slope_azimuth_deg: {type: number, default: 200.0}
          roughness_amplitude_m: {type: number, minimum: 0, default: 8.0}
          roughness_wavelength_max_m: {type: number, exclusiveMinimum: 0, default: 2000.0}
          roughness_wavelength_min_m: {type: number, exclusiveMinimum: 0, default: 2.0}
          roughness_hurst: {type: number, exclusiveMinimum: 0, maximum: 1.5, default: 0.7}
          channels_per_km2: {type: number, minimum: 0, default: 2.0}
          channel_width_m: {$ref: "#/$defs/range2", default: [80.0, 200.0]}
          channel_depth_m: {$ref: "#/$defs/range2", default: [15.0, 40.0]}
          gullies_per_km2: {type: number, minimum: 0, default: 60.0}
          gully_width_m: {$ref: "#/$defs/range2", default: [10.0, 30.0]}
          gully_depth_m: {$ref: "#/$defs/range2", default: [1.5, 5.0]}
          tile_size_m: {type: number, exclusiveMinimum: 0, default: 256.0}
      vehicle:
        type: object
        additionalProperties: false
        default: {}
        properties:
          speed_m_s: {type: number, exclusiveMinimum: 0, default: 2.0}
          altitude_m: {type: number, exclusiveMinimum: 0, default: 100.0}
          ping_rate_hz: {type: number, exclusiveMinimum: 0, default: 2.5}
          terrain_follow_smoothing_m: {type: number, minimum: 0, default: 60.0}
          cross_track_sigma_m: {type: number, minimum: 0, default: 2.0}
          cross_track_correlation_m: {type: number, exclusiveMinimum: 0, default: 150.0}
          heading_wander_deg: {type: number, minimum: 0, default: 1.0}
          roll_amplitude_deg: {type: number, minimum: 0, default: 1.0}
          roll_period_s: {type: number, exclusiveMinimum: 0, default: 7.0}
          pitch_amplitude_deg: {type: number, minimum: 0, default: 0.5}
          pitch_period_s: {type: number, exclusiveMinimum: 0, default: 11.0}
          heave_amplitude_m: {type: number, minimum: 0, default: 0.15}
          heave_period_s: {type: number, exclusiveMinimum: 0, default: 9.0}
          attitude_noise_deg: {type: number, minimum: 0, default: 0.1}
      sonar:
        type: object
        additionalProperties: false
        default: {}
        properties:
          n_beams: {type: integer, minimum: 2, default: 400}
          swath_deg: {type: number, exclusiveMinimum: 0, maximum: 170, default: 120.0}
          max_range_m: {type: number, exclusiveMinimum: 0, default: 300.0}
          range_noise_m: {type: number, minimum: 0, default: 0.02}
          range_noise_per_m: {type: number, minimum: 0, default: 0.001}
          range_noise_angle_gain: {type: number, minimum: 0, default: 2.0}
          beam_angle_noise_deg: {type: number, minimum: 0, default: 0.05}
          spike_probability: {type: number, minimum: 0, maximum: 1, default: 0.0005}
          missing_nadir: {type: number, minimum: 0, maximum: 1, default: 0.03}
          missing_edge: {type: number, minimum: 0, maximum: 1, default: 0.55}
          missing_exponent: {type: number, exclusiveMinimum: 0, default: 4.0}
          max_incidence_deg: {type: number, exclusiveMinimum: 0, maximum: 90, default: 85.0}
          march_step_m: {type: number, exclusiveMinimum: 0, default: 0.5}

  protocol:
    type: object
    additionalProperties: false
    default: {}
    properties:
      length_scale:
        type: number
        exclusiveMinimum: 0
        default: 1.0
        description: >
          the survey's size relative to DotsonEast's (1 = the paper: ~100 m altitude, ~350 m
          swath). Every length of the protocol that the config does not give (submaps'
          voxel, pairs' translation, jitter and registrability lengths, metrics' resolution
          and distance_scale) and every *_m default of a classical method's params is the
          paper's times this; a learned method sees the clouds divided by it (the scale it
          was trained at) and its translation is multiplied back (mbesreg.length_scale)

  submaps:
    type: object
    additionalProperties: false
    default: {}
    properties:
      pings_per_submap: {type: integer, minimum: 1, default: 100}
      ping_step: {type: integer, minimum: 1, default: 20}
      voxel_size_m: {type: number, exclusiveMinimum: 0, default: 1.0}

  pairs:
    type: object
    additionalProperties: false
    default: {}
    properties:
      overlaps:
        type: array
        items: {type: number, enum: [0.2, 0.4, 0.6, 0.8, 1.0]}
        minItems: 1
        uniqueItems: true
        default: [0.2, 0.4, 0.6, 0.8, 1.0]
        description: pair-overlap ratios r; effective overlap = 0.5 r
      seed: {type: integer, minimum: 0, default: 0}
      crop_keep: {type: number, exclusiveMinimum: 0, maximum: 1, default: 0.7}
      num_points: {type: integer, minimum: 1, default: 10000}
      forbidden_cos: {type: number, minimum: 0, maximum: 1, default: 0.9}
      enforce_forbidden_direction: {type: boolean, default: true}
      rot_max_z_deg: {type: number, minimum: 0, maximum: 180, default: 10.0}
      trans_max_m: {$ref: "#/$defs/vec3", default: [40.0, 40.0, 2.0]}
      jitter_sigma_m: {$ref: "#/$defs/vec3", default: [0.5, 0.5, 0.2]}
      jitter_clip_m: {$ref: "#/$defs/vec3", default: [2.5, 2.5, 1.0]}
      registrability_cell_m:
        type: number
        exclusiveMinimum: 0
        default: 2.0
        description: cell of the height map each pair's registrability is computed on
      registrability_smoothing_m:
        type: number
        minimum: 0
        default: 2.0
        description: Gaussian smoothing of that height map before its gradients (0 = none)

  benchmark:
    type: object
    additionalProperties: false
    default: {}
    properties:
      splits:
        type: array
        items: {$ref: "#/$defs/split_name"}
        minItems: 1
        uniqueItems: true
        default: [test]
        description: splits the methods are evaluated on
      shard_size: {type: integer, minimum: 1, default: 20, description: "pairs per prediction job (the evaluated levels' pairs laid end to end)"}
      pair_timeout_s: {type: number, exclusiveMinimum: 0, default: 300, description: "per pair; a slower pair is recorded as timeout"}
      device: {type: string, enum: [auto, cpu, cuda], default: auto, description: "learned methods"}

  training:
    type: object
    additionalProperties: false
    default: {}
    properties:
      overlaps:
        type: array
        items: {type: number, enum: [0.2, 0.4, 0.6, 0.8, 1.0]}
        minItems: 1
        uniqueItems: true
        default: [0.4, 0.6, 0.8, 1.0]
        description: >
          training-pair levels; the paper's 29,046 training pairs are exactly the 0.4-1.0
          levels (add 0.2 for the code's 36,305)
      validation_overlaps:
        type: array
        items: {type: number, enum: [0.2, 0.4, 0.6, 0.8, 1.0]}
        minItems: 1
        uniqueItems: true
        default: [0.4, 0.6, 0.8, 1.0]
        description: validation-pair levels (model selection)
      seed:
        type: integer
        minimum: 0
        default: 0
        description: seed of the learned methods' initialisation and sampling
      augment:
        type: string
        enum: [fresh, fixed]
        default: fresh
        description: >
          fresh: every epoch draws new training pairs from the train split's submaps (a new
          crop, yaw, translation, resampling and jitter per pair and epoch, the pairs
          section's distributions); fixed: the train split's pair files, the same every epoch

  metrics:
    type: object
    additionalProperties: false
    default: {}
    properties:
      resolution_m: {type: number, exclusiveMinimum: 0, default: 2.0, description: "consistency grid = 2 voxel sizes"}
      distance_scale:
        type: number
        exclusiveMinimum: 0
        default: 1.0
        description: >
          scales the metrics' distance thresholds (recall's RTE < 10 m, IR/FMR's 2 m and
          their 0-10 m sweep) for surveys at another scale than DotsonEast (1 = the paper)

  figures:
    type: object
    additionalProperties: false
    default: {}
    properties:
      example_pair:
        type: object
        additionalProperties: false
        default: {}
        properties:
          split: {$ref: "#/$defs/split_name", default: test}
          overlap: {type: number, enum: [0.2, 0.4, 0.6, 0.8, 1.0], default: 0.6}
          index: {type: integer, minimum: 0, default: 0}
      tsne_points: {type: integer, minimum: 10, default: 1500}
      seed: {type: integer, minimum: 0, default: 0}

  methods:
    type: object
    description: method name -> adapter and parameters; every method is benchmarked
    default: {}
    propertyNames: {pattern: "^[A-Za-z0-9][A-Za-z0-9_]*$"}
    additionalProperties: {$ref: "#/$defs/method"}
