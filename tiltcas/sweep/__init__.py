"""Sweeps over gaits: exploration, the atlases, the robust atlas, stores and executors.

* :mod:`tiltcas.sweep.explore`: alpha2M of Eq. (26) along the directions (23)-(25);
* :mod:`tiltcas.sweep.atlas`, :mod:`tiltcas.sweep.atlas_plots`: the atlas over region (22),
  Figs. 20-23;
* :mod:`tiltcas.sweep.robust`: each grid gait on N seeded plant variants;
* :mod:`tiltcas.sweep.atlas4d`, :mod:`tiltcas.sweep.query`, :mod:`tiltcas.sweep.atlas4d_plots`:
  the 4-D atlas over (alpha1..alpha4), its queries and figures;
* :mod:`tiltcas.sweep.store`: the resumable SQLite store;
* :mod:`tiltcas.sweep.executors`: serial, process and Dask executors.
"""
