"""Closed forms of the Anny body for the loops of the fits (the photo fit and its refinement), which
evaluate it hundreds of times where a full ``AnnyBody.forward`` (blending and skinning all of
its ~14 000 vertices, then regressing the keypoints from them) does far more than they need:

- :class:`KeypointModel`: the keypoints alone. A keypoint is a fixed blend of skinned vertices,
  so it is a blend of bone transforms applied to a few summed vectors that are linear in the
  phenotypes' blend coefficients (summed once); the bone chain and the blend coefficients are
  still Anny's own functions.
- :func:`offset_directions`: with pose and shape held, a skinned vertex moves linearly with its
  rest-pose offset, so an offset along the rest normal moves it along one fixed direction.

Both equal ``AnnyBody.forward`` up to float rounding (tests/test_photo.py checks them).
"""

from __future__ import annotations

import torch


class KeypointModel:
    """``body(pose, shape).joints`` without the mesh.

    A keypoint is a fixed blend of skinned vertices, a skinned vertex a blend of bone transforms
    applied to its rest position, and a rest position linear in the blend coefficients; so

        joint_k = sum_j T_j [A_kj; a_kj],   A_kj = A0_kj + sum_c coeff_c Ac_ckj

    with T_j (3, 4) the skinning transform of bone j, A0, Ac the regressor-and-skin-weighted
    template and blend shapes and a_kj the weight bone j has in keypoint k. A0, Ac and a are
    summed once (float64); an iteration then costs a (C x K J) product instead of blending and
    skinning every vertex.

    Args:
        body: the :class:`~diffav.body.anny_body.AnnyBody`.
    """

    def __init__(self, body):
        m = body._anny
        self.body = body
        W = body._keypoints.regression_weights.double()  # (K, V) dense, but some 16 000 non-zeros
        K, J, C = W.shape[0], body.num_joints, m.blendshapes.shape[0]
        k, v = torch.nonzero(W, as_tuple=True)
        verts, col = torch.unique(v, return_inverse=True)  # the regressor's vertices; n's column
        # (S, 1 + C, 3): their template positions and blend shapes
        shapes = torch.cat([m.template_vertices[verts, None], m.blendshapes[:, verts].permute(1, 0, 2)], 1).double()
        bones, weights = m.vertex_bone_indices[v].long(), m.vertex_bone_weights[v].double()  # (n, slots)
        # (K J, S) sparse: the weight keypoint k gives vertex s through bone j
        rows = (k[:, None] * J + bones).reshape(-1)
        vals = (W[k, v][:, None] * weights).reshape(-1)
        cols = col[:, None].expand_as(bones).reshape(-1)
        keep = vals != 0
        M = torch.sparse_coo_tensor(torch.stack([rows[keep], cols[keep]]), vals[keep], (K * J, len(verts)), check_invariants=False)
        A = torch.sparse.mm(M.coalesce(), shapes.reshape(len(verts), -1))
        a = torch.zeros(K * J, dtype=torch.float64).index_add_(0, rows[keep], vals[keep])
        A = A.reshape(K, J, C + 1, 3)
        self.A0 = A[:, :, 0].to(body.dtype)  # (K, J, 3)
        self.Ac = A[:, :, 1:].permute(2, 0, 1, 3).contiguous().to(body.dtype)  # (C, K, J, 3)
        self.a = a.reshape(K, J).to(body.dtype)  # (K, J)

    def rest_bone_poses(self, coeffs: torch.Tensor) -> torch.Tensor:
        """(B, J, 4, 4) Anny's rest bone poses of blend coefficients (B, C): its rest model
        without the rest vertices (the cached-orientation variant Anny ships with)."""
        import roma
        from anny.skinning.skinning import apply_linear_blendshape

        m = self.body._anny
        if m.bone_orientation != "cached":  # the rest model needs the vertices: take Anny's
            return m.get_rest_model(coeffs)["rest_bone_poses"]
        heads = apply_linear_blendshape(m.template_bone_heads, m.bone_heads_blendshapes, coeffs)
        M = m.bone_template_orientation_matrices[None] + torch.einsum("ba,akij->bkij", coeffs, m.bone_orientation_blendshapes)
        orientation = roma.special_procrustes(M)
        if m.rest_orientation_refiner is not None:
            orientation = m.rest_orientation_refiner(orientation, heads)
        poses = roma.Rigid(linear=orientation, translation=heads).to_homogeneous()
        if m.root_identity_orientation:
            poses[:, 0, :3, :3] = torch.eye(3, device=poses.device, dtype=poses.dtype)
        return poses

    def _joints(self, T: torch.Tensor, coeffs: torch.Tensor) -> torch.Tensor:
        """(B, K, 3) local keypoints of bone transforms T (B, J, 4, 4) and coefficients (B, C)."""
        A = self.A0 + torch.einsum("bc,ckjd->bkjd", coeffs, self.Ac)  # (B, K, J, 3)
        return torch.einsum("bjrd,bkjd->bkr", T[..., :3, :3], A) + torch.einsum("bjr,kj->bkr", T[..., :3, 3], self.a)

    def local_joints(self, pose: torch.Tensor, shape: torch.Tensor, coeffs: torch.Tensor | None = None) -> torch.Tensor:
        """(B, K, 3) keypoints in Anny's axes before the global orientation (which does not
        move them relative to each other): pose (B, J, 3), shape (B, 6) phenotypes (``coeffs``:
        their :func:`phenotype_coeffs`, when already computed)."""
        coeffs = phenotype_coeffs(self.body, shape) if coeffs is None else coeffs
        T, _ = self.body._anny.get_bone_transforms(self.body._deltas(pose), self.rest_bone_poses(coeffs).expand(pose.shape[0], -1, 4, 4))
        return self._joints(T, coeffs)

    def with_vertices(self, pose: torch.Tensor, shape: torch.Tensor, offsets: torch.Tensor | None = None):
        """``body(pose, shape, offsets)``'s (B, V, 3) vertices and (B, K, 3) keypoints, world frame,
        with one skinning (see :func:`posed_vertices`): the keypoints come from the bone
        transforms the skinning used."""
        vertices, T, coeffs = _posed(self.body, pose, shape, offsets)
        return vertices, self._joints(T, coeffs) @ _global_rot(self.body, pose[:, 0]).transpose(1, 2)

    def orient(self, local: torch.Tensor, root: torch.Tensor) -> torch.Tensor:
        """(B, K, 3) world keypoints of :meth:`local_joints` under the world global orientation
        ``root`` (B, 3), as ``AnnyBody.forward`` applies it."""
        return local @ _global_rot(self.body, root).transpose(1, 2)

    def __call__(self, pose: torch.Tensor, shape: torch.Tensor, coeffs: torch.Tensor | None = None) -> torch.Tensor:
        """(B, K, 3) world keypoints: ``body(pose=pose, shape=shape).joints``."""
        return self.orient(self.local_joints(pose, shape, coeffs), pose[:, 0])


def phenotype_coeffs(body, shape: torch.Tensor) -> torch.Tensor:
    """(B, C) Anny's blend coefficients of phenotypes (B, 6) (no local changes, no face), as
    ``AnnyBody.rest_model`` computes them."""
    m = body._anny
    B = shape.shape[0]
    return m._get_phenotype_blendshape_coefficients(
        shape,
        torch.zeros(B, len(m.local_change_labels), dtype=body.dtype, device=shape.device),
        torch.zeros(B, len(m.facial_action_labels), dtype=body.dtype, device=shape.device),
    )


def _global_rot(body, root: torch.Tensor) -> torch.Tensor:
    """(B, 3, 3) Anny axes -> world, then the global orientation ``root`` (B, 3)."""
    import roma

    return roma.rotvec_to_rotmat(root) @ body.anny_to_world


def _posed(body, pose: torch.Tensor, shape: torch.Tensor, offsets: torch.Tensor | None):
    """(vertices (B, V, 3) world, bone transforms (B, J, 4, 4), coefficients (B, C)) of
    :func:`posed_vertices`."""
    m = body._anny
    coeffs = phenotype_coeffs(body, shape)
    rest = m.get_rest_model(coeffs)
    T, _ = m.get_bone_transforms(body._deltas(pose), rest["rest_bone_poses"].expand(pose.shape[0], -1, 4, 4))
    rest_v = rest["rest_vertices"] if offsets is None else rest["rest_vertices"] + offsets @ body.anny_to_world  # world -> Anny: C^T
    return m.get_skinned_vertices(rest_v, T) @ _global_rot(body, pose[:, 0]).transpose(1, 2), T, coeffs


def posed_vertices(body, pose: torch.Tensor, shape: torch.Tensor, offsets: torch.Tensor | None = None) -> torch.Tensor:
    """(B, V, 3) world ``body(pose, shape, offsets).vertices`` (pose (B, J, 3), shape (B, 6),
    offsets (B, V, 3) world or None) with one skinning: ``AnnyBody.forward`` also skins the bare
    body, only to regress the keypoints from it."""
    return _posed(body, pose, shape, offsets)[0]


def offset_directions(body, pose: torch.Tensor, shape: torch.Tensor, normals: torch.Tensor) -> torch.Tensor:
    """(V, 3) how far each posed world vertex moves per metre of rest-pose offset along
    ``normals`` (V, 3, world frame, as ``offsets`` are given to ``AnnyBody.forward``), for pose
    (1, J, 3) and shape (1, 6): with pose and shape held, ``body(pose, shape, offsets0 + d[:, None]
    * normals).vertices[0]`` is ``body(pose, shape, offsets0).vertices[0] + d[:, None] * this``.
    Linear blend skinning maps a rest offset o (Anny axes) to sum_i w_i R_i o, and Anny's
    forward takes world offsets to Anny axes (C^T) and the skinned result back (G)."""
    import roma

    m = body._anny
    C = body.anny_to_world
    rest = body.rest_model(shape)
    T, _ = m.get_bone_transforms(body._deltas(pose), rest["rest_bone_poses"])
    R = T[0, :, :3, :3]  # (J, 3, 3)
    B = (m.vertex_bone_weights.to(R.dtype)[..., None, None] * R[m.vertex_bone_indices.long()]).sum(1)  # (V, 3, 3)
    G = roma.rotvec_to_rotmat(pose[0, 0]) @ C  # Anny -> world, then the global orientation
    return ((normals.to(R.dtype) @ C)[:, None, :] * B).sum(-1) @ G.T


class StandingHeight:
    """The body's height at rest (soles to crown, metres) as a function of its phenotypes,
    without the mesh: rest vertices are linear in the blend coefficients, and the crown and the
    soles are among a few vertices (the highest and lowest of the mean body and of each
    phenotype at its ends), so the height is the spread of those few blended vertices. Equals
    the vertical extent of the rest mesh (``body(shape=shape).rest_vertices``) up to float
    rounding (tests/test_fit_depth.py checks it across shapes); the mesh posed at zero pose
    differs from it by up to about a centimetre (Anny's skinning of the rest bones). 10 ms a
    forward and backward on one core, nearly all of it the blend coefficients (pass them when
    computed).

    Args:
        body: the :class:`~diffav.body.anny_body.AnnyBody`.
        candidates: how many of the highest and of the lowest vertices of each probe body to keep.
    """

    def __init__(self, body, candidates: int = 128):
        m = body._anny
        up = 2  # Anny is Z-up
        n = body.shape_dim
        probes = [torch.full((n,), 0.5, dtype=body.dtype)]
        for i in range(n):
            for end in (0.0, 1.0):
                s = torch.full((n,), 0.5, dtype=body.dtype)
                s[i] = end
                probes.append(s)
        top, bottom = set(), set()
        with torch.no_grad():
            for s in probes:
                z = m.get_rest_model(phenotype_coeffs(body, s[None]))["rest_vertices"][0, :, up]
                order = torch.argsort(z)
                bottom.update(order[:candidates].tolist())
                top.update(order[-candidates:].tolist())
        self.body = body
        self.top = torch.tensor(sorted(top))
        self.bottom = torch.tensor(sorted(bottom))
        idx = torch.cat([self.top, self.bottom])
        self.template = m.template_vertices[idx, up].to(body.dtype)  # (N,)
        self.blend = m.blendshapes[:, idx, up].to(body.dtype)  # (C, N)

    def __call__(self, shape: torch.Tensor, coeffs: torch.Tensor | None = None) -> torch.Tensor:
        """(B,) height in metres of phenotypes (B, 6); ``coeffs``: their blend coefficients
        (:func:`phenotype_coeffs`), when already computed."""
        coeffs = phenotype_coeffs(self.body, shape) if coeffs is None else coeffs
        z = self.template + coeffs @ self.blend  # (B, N)
        nt = len(self.top)
        return z[:, :nt].max(1).values - z[:, nt:].min(1).values
