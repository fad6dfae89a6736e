"""Helper modules of ``benchmarks/resolution_sweep.py`` (issue 7).

Plain modules, imported after inserting the ``benchmarks`` folder into ``sys.path``
(``import sweep.gradients``); nothing here is installed with geomap.

- :mod:`sweep.geometry`: batched polyline geometry in metres (resampling, nearest points,
  Chamfer distance, the perturbations of the study).
- :mod:`sweep.gradients`: the dice loss and the gradient-quality metrics.
- :mod:`sweep.backend`: the renderers the study calls (geomap.render, or the dense
  obviously-correct stand-in used as the cost baseline), raster IoU on the AP_raster canvas.
- :mod:`sweep.fit`: fitting by gradient descent.
- :mod:`sweep.studies`: the studies and their tables.
"""
