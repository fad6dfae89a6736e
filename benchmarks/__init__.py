"""Benchmarks of geomap, run as scripts (``python benchmarks/NAME.py``); a package only so that
the tests can import their helpers."""
