"""Mapping: voxel occupancy, its distance field, and the body-centred sliding window."""
