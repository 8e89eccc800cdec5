"""Photo -> avatar: read a photo of a person (and optionally a mask, 2D keypoints, garment
labels), fit the body and camera to it, take partial UV maps through the fitted body, complete
them, assemble and check the avatar.

Modules: :mod:`inputs` (files and their checks), :mod:`detect` (MediaPipe mask and keypoints,
the optional ``photo`` extra), :mod:`prior` (the fit's pose parameters and priors), :mod:`fit`
(keypoints, then a differentiable silhouette), :mod:`partial` (texel -> pixel partial maps),
:mod:`parser` (the garment parser network), :mod:`refine` (texture and camera refinement through
the differentiable renderer), :mod:`flat` (even-light renders and the re-render check),
:mod:`animate` (turntable, reposing, reshaping), :mod:`report`, :mod:`pipeline` (the whole job
behind ``diffav avatar``) and :mod:`synthetic` (photos with a known body and camera, for tests
and benchmarks).
"""
