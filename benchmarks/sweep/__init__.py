"""Helper modules of ``benchmarks/resolution_sweep.py``; nothing here is installed with geomap.

``import sweep.gradients`` when the script runs (its folder is on ``sys.path``), ``import
benchmarks.sweep.gradients`` from the tests.

- :mod:`sweep.geometry`: batched polyline geometry in metres (resampling, nearest points,
  Chamfer distance, the perturbations of the study).
- :mod:`sweep.gradients`: the gradient-quality metrics (the dice loss is geomap's).
- :mod:`sweep.backend`: raster IoU on the AP_raster canvas (the renderers are geomap's:
  ``geomap.render.render_elements`` and, as the cost baseline, ``geomap.render.reference``).
- :mod:`sweep.fit`: fitting by gradient descent.
- :mod:`sweep.studies`: the studies and their tables.
"""
