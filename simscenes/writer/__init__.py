"""The nuScenes v1.0 writer: per-scene table parts, JPEGs, point clouds, then the global tables."""
