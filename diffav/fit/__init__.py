"""The fitting core shared by the photo fit (:mod:`diffav.photo.fit`, :mod:`diffav.photo.refine`)
and the scan registration (:mod:`diffav.registration.fit`, :mod:`diffav.registration.refine`).

- :mod:`~diffav.fit.robust`: the one robust loss (Geman-McClure, its scaling explicit);
- :mod:`~diffav.fit.terms`: the objective terms: keypoint reprojection (through
  :func:`diffav.render.camera.project_points`, the one projection), the silhouette through the
  Dr.Jit bridge, the Laplacian;
- :mod:`~diffav.fit.surface`: the scan as a target and the scan-to-surface energy;
- :mod:`~diffav.fit.prior`: the pose space of the body's bones and its priors (pose, limits, shape);
- :mod:`~diffav.fit.loop`: the one optimiser loop, which keeps the best state.

A layer above body/ and render/, below photo/ and registration/ (pyproject's import-linter
contract keeps it so).
"""
