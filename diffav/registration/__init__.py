"""Registration of real (or generated) scans to the body model, and their ground truth in UV.

``diffav register SCAN --out DIR`` (:mod:`diffav.cli.register_cmd`) runs
:func:`diffav.registration.pipeline.register_scan`:

1. :mod:`~diffav.registration.scan`: read any mesh trimesh reads; find (or take) its units and
   up axis; move it into the diffav frame (Y up, metres).
2. :mod:`~diffav.registration.views` + :mod:`~diffav.registration.keypoints`: render 8 orbit
   views with Mitsuba and find COCO-17 joints in each with MediaPipe 0.10.14 (or read them from
   a ``--keypoints`` JSON).
3. :mod:`~diffav.registration.fit` with the pose prior of :mod:`~diffav.fit.prior`
   (Anny has no learned one: joint limits and a Gaussian around standing poses): keypoint
   initialisation, pose and shape to the scan's surface, then free vertices A tied to the body
   (Geman-McClure surface terms, ``sum_i w_i |A_i - M_i|^2`` stiffer on hands, feet and face).
   The scan and the fit are then turned so the body faces +Z, its root at the origin.
4. :mod:`~diffav.registration.refine`: differentiable-render refinement of A (silhouette and
   colour) through :mod:`diffav.render.bridge`, measured before and after.
5. :mod:`~diffav.registration.bake`: texture (closest scan point per texel), displacement
   (tangent frame, :class:`~diffav.uv.DisplacementCodec`), the scan's UVs in the body's layout;
   :mod:`~diffav.registration.segment`: labels of 20 views stitched in UV by alpha-expansion.
6. :mod:`~diffav.registration.writer`: a subject folder like the generated ones (so
   ``diffav dataset build`` reads it), with :mod:`~diffav.registration.metrics` and a contact
   sheet (:mod:`~diffav.registration.sheet`).

MediaPipe and PyMaxflow are optional (``pip install 'diffav[register]'``) and imported only
when used.
"""
