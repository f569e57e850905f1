"""furrow.jobs: the commands' work, one module per command that does work, named after it.

- :mod:`furrow.jobs.run`: ``furrow run``, the main job (one log in, the output folder out);
- :mod:`furrow.jobs.calibrate`: ``furrow calibrate``, the vehicle's zero condition;
- :mod:`furrow.jobs.smooth`: ``furrow smooth``, the factor graph of one log into a folder;
- :mod:`furrow.jobs.vo`: ``furrow vo``, stereo visual odometry of one log into a folder;
- :mod:`furrow.jobs.simulate`: ``furrow simulate``, a synthetic field run into a folder;
- :mod:`furrow.jobs.inspect`: ``furrow inspect``, what is in an input and what furrow uses;
- :mod:`furrow.jobs.train`: ``furrow train`` and ``furrow classify``;
- :mod:`furrow.jobs.map`: ``furrow map``, the far-range map as a job (also inside ``furrow run``
  and ``furrow train``);
- :mod:`furrow.jobs.batch`: ``furrow batch``, many runs on dask.distributed;
- :mod:`furrow.jobs.demo`: ``furrow demo``, the whole job on simulated data;
- :mod:`furrow.jobs.chain`: the chain from raw input to FeatureTables that the jobs share
  (and ``furrow features``);
- :mod:`furrow.jobs.export`: ``furrow export mcap``, results.mcap for an existing output;
- :mod:`furrow.jobs.results`: the notebook API, ``furrow.run(...)`` and ``furrow.load(out)``.

Nothing is imported here, so that ``furrow --help`` stays instant; import the module you need.
"""
