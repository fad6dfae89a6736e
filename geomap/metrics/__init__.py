"""geomap.metrics (filled by its issue)."""
