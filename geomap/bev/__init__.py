"""geomap.bev (filled by its issue)."""
