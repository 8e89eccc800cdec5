"""The one place where torch meets Dr.Jit: a differentiable Mitsuba render as a torch op.

Torch vertices and texture go in, a torch image comes out, and ``loss.backward()`` flows back
into both through Mitsuba's differentiable integrators. Nothing else in diffav converts between
the two frameworks.

Speed levers, measured in ``eval/bench_render.py``: the scene is built once and only its
parameters change between iterations; spp is low (2 by default); the projective integrator's
visibility guiding is off (``guiding="none"``: about 35x faster than the default octree on a
silhouette, and the loss fell as fast in our runs). ``dr.freeze`` aborted the process in
Dr.Jit 1.5 on this kind of scene, so it is not used.

What a step costs now (the photo fit's silhouette, 160x80 px, 2 spp, 2 cores: 93 ms): about a
third is Mitsuba rebuilding Embree's BVH after ``params.update()`` moves the vertices (32 ms for
the body's 27 400 faces; Mitsuba 3.9.1 builds at ``RTC_BUILD_QUALITY_HIGH``, fixed in its
``scene_embree.inl``, and its Embree reads no ``.embree3`` config), 35 ms the backward (15.6 ms
of it the one-thread traversal, see :meth:`DiffRenderer._single_thread_traversal`), 4 ms the
render, the rest torch. A coarser mesh would cut the rebuild, but its outline lies inside the
body's (IoU 0.995 at half the faces, 0.982 at a quarter).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from diffav.core.mesh import RenderMesh
from diffav.errors import InputError
from diffav.render.backend import ensure_backend
from diffav.render.camera import Camera
from diffav.render.scene import RenderScene, RenderSettings, ScenePreset, load_preset


@dataclass
class DiffRenderConfig:
    """Settings of the differentiable renderer.

    Attributes:
        spp: samples per pixel, primal and adjoint.
        integrator: ``direct_projective`` (colour and silhouette-edge gradients w.r.t. vertices),
            or ``prb`` (colour/texture gradients only, no visibility gradients; faster).
        guiding: visibility-guiding of the projective integrator: ``none``, ``grid`` or ``octree``.
        mode: ``rgb`` renders the lit, textured mesh over the preset's ambient colour;
            ``silhouette`` renders 1 on the subject and 0 elsewhere (black subject on a white dome,
            inverted).
        deterministic: run the racy part of the backward pass on one Dr.Jit thread. Its
            gradients are scattered into the vertices with float atomics, and with several
            threads their order (so the last bits of the sum) changes from run to run; an
            optimisation then drifts apart. Only the traversal that scatters runs on one thread
            (see :meth:`DiffRenderer._single_thread_traversal`); the forward and the backward's
            sampling keep them all.
    """

    spp: int = 2
    integrator: str = "direct_projective"
    guiding: str = "none"
    mode: str = "rgb"
    deterministic: bool = True

    def __post_init__(self):
        if self.spp <= 0:
            raise InputError(f"spp must be positive, got {self.spp}")
        if self.integrator not in ("direct_projective", "prb_projective", "prb", "direct"):
            raise InputError(f"unknown differentiable integrator '{self.integrator}'")
        if self.mode not in ("rgb", "silhouette"):
            raise InputError(f"unknown mode '{self.mode}'; use 'rgb' or 'silhouette'")


class DiffRenderer:
    """A reusable differentiable render of one mesh from one camera.

    Args:
        mesh: the mesh; its vertex count and texture size are fixed for the renderer's life.
        camera: the view.
        preset: lighting; its ``ambient`` colour is the visible background here.
        config: see :class:`DiffRenderConfig`.
    """

    def __init__(
        self,
        mesh: RenderMesh,
        camera: Camera,
        preset: ScenePreset | None = None,
        config: DiffRenderConfig | None = None,
    ):
        ensure_backend(differentiable=True)
        import drjit as dr
        import mitsuba as mi

        self.config = cfg = config or DiffRenderConfig()
        preset = preset or load_preset("studio")
        if cfg.mode == "silhouette":
            preset = ScenePreset(name="silhouette", lights=[], ambient=1.0, background=(1.0, 1.0, 1.0))
            mesh = RenderMesh(mesh.vertices, mesh.faces, mesh.uv, None, None, albedo=(0.0, 0.0, 0.0), name=mesh.name)
        integrator = {"type": cfg.integrator, "hide_emitters": False}
        if cfg.integrator.endswith("projective"):
            integrator["guiding"] = cfg.guiding
            if cfg.mode == "silhouette":
                # A black subject under an even white sky: the continuous derivative (shading
                # inside the outline) and the indirect one (shadows on the subject) are both
                # exactly zero, so only the primarily visible silhouette is sampled; the
                # gradients stay bit for bit the same, at about half the backward's cost.
                integrator["sppc"] = 0
                integrator["sppi"] = 0
        if cfg.integrator.startswith("prb"):
            integrator["max_depth"] = 3
        self.rs = RenderScene([mesh], camera, preset, RenderSettings(spp=cfg.spp, sampler="independent"), integrator)
        self.mesh = mesh
        self.camera = camera
        self._vkey = f"{mesh.name}.vertex_positions"
        self._tkey = f"{mesh.name}.bsdf.brdf_0.reflectance.data"
        self.has_texture = self._tkey in self.rs.params
        self._dr, self._mi = dr, mi
        self._bind()

    def _bind(self) -> None:
        """Traverse the scene again for the optimised parameters only. A separate traversal:
        keep() on the scene's own parameter map would drop the sensor and light transforms that
        set_camera moves."""
        params = self._mi.traverse(self.rs.scene)
        params.keep([self._vkey] + ([self._tkey] if self.has_texture else []))
        self._params = params
        self._scene = self.rs.scene
        self._fn = self._make_fn()
        if self.config.deterministic:
            self._single_thread_traversal(self.rs.scene.integrator())

    def _make_fn(self):
        dr, mi = self._dr, self._mi
        params, scene, vkey, tkey = self._params, self.rs.scene, self._vkey, self._tkey
        has_tex = self.has_texture
        silhouette = self.config.mode == "silhouette"

        @dr.wrap(source="torch", target="drjit")
        def render_op(vertices, texture, spp, seed):
            # Assign .array: assigning the TensorXf itself loses the gradient (Dr.Jit 1.5).
            params[vkey] = vertices.array
            if has_tex:
                params[tkey] = texture
            params.update()
            img = mi.render(scene, params, spp=spp, spp_grad=spp, seed=seed)
            return 1.0 - img[..., 0:1] if silhouette else img[..., :3]

        return render_op

    def __call__(self, vertices: torch.Tensor, texture: torch.Tensor | None = None, seed: int = 0) -> torch.Tensor:
        """Render.

        Args:
            vertices: (V, 3) float32 render-mesh vertices (seams split), metres.
            texture: (H, W, 3) float32 linear RGB, the size given at construction; None keeps it.
                Ignored in silhouette mode.
            seed: sampler seed; vary it across iterations for unbiased gradients.
        Returns:
            (H_img, W_img, 3) linear RGB, or (H_img, W_img, 1) silhouette in [0, 1].
        """
        if vertices.shape != (len(self.mesh.vertices), 3):
            raise InputError(f"vertices must be ({len(self.mesh.vertices)}, 3), got {tuple(vertices.shape)}")
        if texture is None or self.config.mode == "silhouette":  # a silhouette ignores colour
            if self.has_texture:
                texture = torch.from_numpy(np.asarray(self.mesh.texture, np.float32))
            else:
                texture = torch.zeros(1, 1, 3)
        elif not self.has_texture:
            raise InputError("this renderer's mesh has no texture to optimise; build it with one")
        elif texture.shape != tuple(self.mesh.texture.shape):
            raise InputError(f"texture must be {tuple(self.mesh.texture.shape)}, got {tuple(texture.shape)}")
        # Inputs must be float32 and contiguous for the zero-copy DLPack exchange.
        v, tex = vertices.float().contiguous(), texture.float().contiguous()
        return self._fn(v, tex, int(self.config.spp), int(seed))

    def _single_thread_traversal(self, integrator) -> None:
        """Run the one racy part of the backward on one Dr.Jit thread. Mitsuba's backward first
        builds the attached image (``render_ad``: sampling the silhouette edges and projecting
        them onto the mesh, kernels without scatters that give the same bits on any number of
        threads), then traverses it, and only the traversal scatters gradients into the vertices
        and texels with float atomics, whose order across threads changes the last bits. So
        ``render_ad`` keeps every thread and the traversal after it gets one; the thread count
        is back when ``render_backward`` returns (or raises).

        Why the traversal is not spread over the threads in a fixed order instead (issue 15
        asked for a deterministic backward within 1.2x of the free one): Dr.Jit 1.5 compiles
        the reverse of Mitsuba's vertex and texel gathers as scatter-adds, and its only
        multi-threaded modes for them are float atomics (``ReduceMode.Direct``/``Local``) and
        ``ReduceMode.Expand`` (the default here: one copy of the gradient per thread, summed at
        the end). Expand sums the copies in a fixed order, but nanothread hands the kernel's
        blocks to whichever thread is free, so what each copy holds, and so the last bits,
        changes from run to run (the rgb determinism test fails with ``deterministic=False``).
        ``NoConflicts``/``Permute`` need indices that never repeat, which gradients of shared
        vertices are not. A fixed-order reduction would have to keep every lane's contribution
        and reduce them by index inside Mitsuba's C++ derivative of the mesh lookups, which
        diffav cannot reach. Measured in CPU time (2 cores, loaded; 256² 2 spp rgb), the
        traversal is about half of the backward (0.63 of 1.34 s, render_ad 0.71 s), which puts
        the deterministic step at about 1.3x the free one on two idle cores."""
        dr = self._dr
        render_backward = integrator.render_backward
        render_ad = getattr(integrator, "render_ad", None)  # projective integrators only

        def single_thread_render_ad(scene, sensor, seed, spp, mode):
            img = render_ad(scene, sensor, seed, spp, mode)
            if mode == dr.ADMode.Backward:
                dr.sync_thread()  # launches are asynchronous: never resize the pool under them
                dr.set_thread_count(1)
            return img

        def restoring_render_backward(*args, **kwargs):
            before = dr.thread_count()
            if render_ad is None:  # prb / direct: their backward scatters as it goes, all of it on one thread
                dr.sync_thread()
                dr.set_thread_count(1)
            try:
                return render_backward(*args, **kwargs)
            finally:
                dr.sync_thread()
                dr.set_thread_count(before)

        integrator.render_backward = restoring_render_backward
        if render_ad is not None:
            integrator.render_ad = single_thread_render_ad

    def set_camera(self, camera: Camera) -> None:
        """Change the view (same resolution)."""
        self.rs.set_camera(camera)
        self.camera = camera
        if self.rs.scene is not self._scene:  # a new field of view rebuilds the scene
            self._bind()
