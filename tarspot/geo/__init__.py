"""Geometry: Earth projections (NED <-> WGS 84), camera models and ray-ground projection."""
