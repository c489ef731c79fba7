# The software of every rule, mirroring the pip pins in pyproject.toml, for
# `snakemake --sdm conda` where conda exists. The workflow imports mbesreg from the
# checkout's src/ (see workflow/scripts/_bootstrap.py), so only its dependencies are here.
channels:
  - conda-forge
  - nodefaults
dependencies:
  - python =3.11
  - numpy >=2.0
  - scipy >=1.13
  - zarr >=3.1,<4
  - pandas >=2.2
  - pyarrow >=17
  - matplotlib-base >=3.9
  - scikit-learn >=1.5
  - tqdm >=4.66
  - h5py >=3.10
  - pyproj >=3.6
  - pyyaml >=6
  - jsonschema >=4.20
  - pip
  - pip:
      - open3d-cpu ==0.20.0
      - small-gicp >=1.0.1,<2
      - torch ==2.13.0
      - gsfu >=0.5.1
      - pyxtf >=1.5
