"""The PMAP dataset: execute-and-label generation in simulation, LeRobotDataset storage, real-data import.

- ``config.DatasetConfig``: sizes, splits, balance, candidates per scene, sampler, backend;
- ``generate.generate(config, out)``: parallel (processes or Ray), resumable generation;
- ``lerobot_io``: the LeRobotDataset writer (one episode per sample) and metadata;
- ``pmap.PMAPLeRobotDataset``: samples for the scorer (``reranker.scorer.data.Sample``);
- ``importer.import_lerobot``: PMAP samples from any LeRobotDataset with per-episode success labels;
- ``stats``: label balance, per-family success, feasibility/execution disagreements.
"""
