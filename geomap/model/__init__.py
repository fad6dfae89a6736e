"""geomap.model (filled by its issue)."""
