"""vip3d data side: nuScenes-layout reader (nuscenes_reader), HD-map polylines (maps), typed batches
(batch), clips and frames (dataset), ground truth (ground_truth), splits (splits), sizes (config).

Import each from its module: this package imports none of them, so the torch-free ones (config,
tables, nuscenes_reader, geometry) load without torch (`simscenes view` reads them)."""
