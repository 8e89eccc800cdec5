"""Clothing geometry (rest-pose offsets along the normal) and the scan mesh built from the posed,
clothed body: finer in places, vertices jittered, so that registering it is not an identity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diffav.core.geometry import vertex_adjacency
from diffav.data.synth.config import SynthConfig
from diffav.data.synth.garments import (
    LAYERS,
    GarmentLayout,
    RestGeometry,
    SurfacePoints,
    hairline,
    head_coordinates,
    hood_mask,
    smoothstep,
)
from diffav.data.synth.patterns import fourier_noise

# Wavelength of the wrinkle noise's first octave, metres (a fold every 10 cm or so).
_WRINKLE_SCALE = 0.12


def smooth_vertex_values(values: np.ndarray, faces: np.ndarray, iterations: int, keep: float = 0.5) -> np.ndarray:
    """Laplacian smoothing of per-vertex values (V,) or (V, C) over the mesh's edges.

    Each iteration moves a value ``1 - keep`` of the way to the mean of its neighbours.
    """
    if iterations <= 0:
        return values
    a = vertex_adjacency(faces, len(values))
    deg = np.maximum(np.asarray(a.sum(1)).ravel(), 1.0)
    v = np.asarray(values, np.float64)
    for _ in range(iterations):
        nb = (a @ v) / (deg if v.ndim == 1 else deg[:, None])
        v = keep * v + (1 - keep) * nb
    return v


def clothing_offsets(geom: RestGeometry, layout: GarmentLayout, outfit: dict, cfg: SynthConfig) -> np.ndarray:
    """(V, 3) float32 rest-pose offsets D, metres: each garment's thickness along the rest normal,
    plus its looseness (most where cloth hangs, none where it rests on shoulders or waist) and
    low-frequency wrinkles; hair thickest on the crown. Skin, face and the head's interior stay.
    """
    v = geom.vertices
    nv = len(v)
    w = layout.vertex_weights(geom.faces, nv)  # (V, L)
    thick = np.zeros(len(LAYERS))
    loose = np.zeros(len(LAYERS))
    wrinkle = np.zeros(len(LAYERS))
    garments = {"shirt": outfit["upper"], "jacket": outfit.get("jacket"), "lower": outfit["lower"]}
    for name, spec in garments.items():
        if spec:
            k = LAYERS.index(name)
            thick[k], loose[k], wrinkle[k] = spec["thickness"], spec["looseness"], spec["wrinkle"]
    thick[LAYERS.index("shoes")] = outfit["shoes"]["thickness"]
    hair = outfit["hair"]
    if hair["length"] != "none":
        h, az = head_coordinates(geom, v)
        # Full volume 5 cm inside the hairline, a quarter at the hairline and on hair lying on
        # the neck and back.
        crown = smoothstep(h - hairline(az, hair["front"], hair["back"]), 0.0, 0.05)
        thick[LAYERS.index("hair")] = hair["thickness"]
        hair_profile = 0.25 + 0.75 * crown
    else:
        hair_profile = np.ones(nv)

    # Where cloth hangs: below the shoulders for tops, below the waist for trousers; less on the
    # inner thighs (both legs' cloth would meet).
    y = v[:, 1]
    shoulders = smoothstep(geom.shoulder_y + 0.05 - y, 0.0, 0.2)
    waist_y = geom.hip_y + outfit["lower"]["waist"] * geom.torso_length
    medial = np.clip(-np.sign(v[:, 0]) * geom.normals[:, 0], 0, 1)
    below_waist = smoothstep(waist_y - y, 0.0, 0.15) * (1 - 0.8 * medial * (y < geom.hip_y))
    hang = np.ones((nv, len(LAYERS)))
    hang[:, LAYERS.index("shirt")] = shoulders
    hang[:, LAYERS.index("jacket")] = shoulders
    hang[:, LAYERS.index("lower")] = below_waist
    seed = int(outfit["noise_seed"])
    sway = 0.5 + 0.5 * fourier_noise(v, seed + 21, 0.3, octaves=2)
    folds = np.clip(0.5 + 0.5 * fourier_noise(v, seed + 22, _WRINKLE_SCALE, octaves=3), 0, 1)

    wt = w.copy()
    wt[:, LAYERS.index("hair")] *= hair_profile
    mag = wt @ thick
    mag += (w * hang) @ loose * np.clip(sway, 0, 1)
    mag += (w @ wrinkle) * folds
    hood = outfit.get("hood")
    if hood:
        # The hood's bulk: its thickness on the vertices round the faces it covers.

        on = hood_mask(geom, SurfacePoints.of_faces(geom), hood).astype(np.float64)
        share = np.zeros(nv)
        count = np.zeros(nv)
        for k in range(3):
            np.add.at(share, geom.faces[:, k], on)
            np.add.at(count, geom.faces[:, k], 1.0)
        mag += hood["thickness"] * share / np.maximum(count, 1.0)
    mag = smooth_vertex_values(mag, geom.faces, cfg.border_smoothing)
    # Eyes, mouth and the sockets never move (their vertices may border the face skin).
    still = np.zeros(nv, bool)
    still[geom.faces[geom.interior | geom.eyes].ravel()] = True
    mag[still] = 0.0
    return (np.maximum(mag, 0.0)[:, None] * geom.rest_normals).astype(np.float32)


# ------------------------------------------------------------------------------- scan mesh


@dataclass
class ScanMesh:
    """A textured triangle mesh in OBJ form: positions and texture coordinates indexed apart.

    Attributes:
        vertices: (Vs, 3) float64 positions, metres (welded: one per surface point).
        uv: (Ts, 2) texture coordinates in the body's UV layout (several per seam vertex).
        faces: (Fs, 3) indices into ``vertices``; uv_faces: (Fs, 3) into ``uv``.
        parent: (Fs,) the body face each scan face lies in.
        bary: (Fs, 3) barycentric of each scan face's centre in its parent body face.
    """

    vertices: np.ndarray
    uv: np.ndarray
    faces: np.ndarray
    uv_faces: np.ndarray
    parent: np.ndarray
    bary: np.ndarray


def _subdivide_once(faces, uv_faces, bary, split_edge, num_vertices: int, num_uv: int):
    """Midpoint-split the marked edges of a (faces, uv_faces) mesh, keeping it conforming.

    Args:
        faces: (F, 3) geometric vertex ids; uv_faces: (F, 3) uv ids; bary: (F, 3, 3) barycentric
            of each corner in the parent body face.
        split_edge: callable (a (M,), b (M,)) -> bool (M,), whether geometric edge (a, b) splits;
            it must not depend on the order of a and b.
        num_vertices, num_uv: sizes of the position and uv arrays (new ids follow them).

    Returns:
        faces, uv_faces, bary, per-face index of the source face, and the new midpoints as
        (geometric pairs (Mg, 2), uv pairs (Mu, 2)).
    """
    f, t = faces, uv_faces
    a, b = f, np.roll(f, -1, axis=1)  # edge k runs from corner k to corner k + 1
    split = split_edge(a.ravel(), b.ravel()).reshape(-1, 3)
    # Midpoint ids: one per distinct geometric edge and per distinct uv edge.
    nv, nt = int(num_vertices), int(num_uv)
    gkey = np.minimum(a, b).astype(np.int64) * nv + np.maximum(a, b)
    ta, tb = t, np.roll(t, -1, axis=1)
    tkey = np.minimum(ta, tb).astype(np.int64) * nt + np.maximum(ta, tb)
    gk, ginv = np.unique(gkey[split], return_inverse=True)
    tk, tinv = np.unique(tkey[split], return_inverse=True)
    gmid = np.full(f.shape, -1, np.int64)
    tmid = np.full(f.shape, -1, np.int64)
    gmid[split] = nv + ginv
    tmid[split] = nt + tinv
    gpairs = np.stack([gk // nv, gk % nv], 1)
    tpairs = np.stack([tk // nt, tk % nt], 1)
    bmid = (bary + np.roll(bary, -1, axis=1)) / 2  # (F, 3 edges, 3)

    out_f, out_t, out_b, src = [], [], [], []
    count = split.sum(1)
    for c in (0, 1, 2, 3):
        sel = np.flatnonzero(count == c)
        if not sel.size:
            continue
        if c == 0:
            out_f.append(f[sel]); out_t.append(t[sel]); out_b.append(bary[sel]); src.append(sel)
            continue
        # Rotate each face so its split edges come first (edge 0, then 1, ...).
        if c == 1:
            r = np.argmax(split[sel], axis=1)
        elif c == 2:
            r = (np.argmin(split[sel], axis=1) + 1) % 3  # the unsplit edge becomes edge 2
        else:
            r = np.zeros(len(sel), np.int64)
        idx = (r[:, None] + np.arange(3)) % 3
        rows = sel[:, None]
        F_, T_, B_ = f[rows, idx], t[rows, idx], bary[rows, idx]
        gm, tm, bm = gmid[rows, idx], tmid[rows, idx], bmid[rows, idx]
        # Corner and midpoint records: (geometric, uv, barycentric).
        P = [(F_[:, k], T_[:, k], B_[:, k]) for k in range(3)]
        M = [(gm[:, k], tm[:, k], bm[:, k]) for k in range(3)]
        if c == 1:
            tris = [(P[0], M[0], P[2]), (M[0], P[1], P[2])]
        elif c == 2:
            tris = [(M[0], P[1], M[1]), (P[0], M[0], M[1]), (P[0], M[1], P[2])]
        else:
            tris = [(P[0], M[0], M[2]), (M[0], P[1], M[1]), (M[2], M[1], P[2]), (M[0], M[1], M[2])]
        for tri in tris:
            out_f.append(np.stack([x[0] for x in tri], 1))
            out_t.append(np.stack([x[1] for x in tri], 1))
            out_b.append(np.stack([x[2] for x in tri], 1))
            src.append(sel)
    return (np.concatenate(out_f), np.concatenate(out_t), np.concatenate(out_b), np.concatenate(src), gpairs, tpairs)


def build_scan(posed: np.ndarray, geom: RestGeometry, rng: np.random.Generator, cfg: SynthConfig) -> ScanMesh:
    """The scan mesh of a posed, clothed body.

    The head's interior (mouth, eye sockets) is left out. Triangles in smooth random regions (``cfg.subdivide_fraction`` of the surface) are split in
    four, their neighbours in two or three so no T-junctions remain; the split is decided per
    geometric edge, so both sides of a UV seam split alike and seam copies weld. Every vertex then
    moves a little in its tangent plane (``cfg.jitter`` of the local edge length) and along its
    normal (``cfg.scan_noise``); seam copies share a position, so they move together.

    Args:
        posed: (V, 3) posed clothed body vertices, metres.
        geom: the subject's rest geometry (faces, uv, zero-pose positions for the regions).
        rng: the subject's generator.
    """
    from diffav.uv import vertex_normals

    faces, uvf = geom.faces, geom.uv_faces
    nv = len(posed)
    # Regions to refine: a smooth noise over the zero-pose body, thresholded at the quantile
    # that gives the wanted share of vertices.
    region = fourier_noise(geom.vertices, int(rng.integers(2**31)), 0.35, octaves=2)
    fine = region <= np.quantile(region, cfg.subdivide_fraction) if cfg.subdivide_fraction > 0 else np.zeros(nv, bool)

    def split_edge(a, b):
        return fine[a] & fine[b]

    corners = np.broadcast_to(np.eye(3), (len(faces), 3, 3)).copy()
    f2, t2, b2, src, gpairs, tpairs = _subdivide_once(faces, uvf, corners, split_edge, nv, len(geom.uv))
    verts = np.concatenate([posed, posed[gpairs].mean(1)]) if len(gpairs) else posed.astype(np.float64)
    uv = np.concatenate([geom.uv, geom.uv[tpairs].mean(1)]) if len(tpairs) else geom.uv

    # Jitter in the tangent plane, scaled by the local edge length, plus a little normal noise.
    normals = vertex_normals(verts, f2)
    e = verts[f2] - verts[np.roll(f2, -1, axis=1)]
    elen = np.linalg.norm(e, axis=2)
    local = np.zeros(len(verts))
    cnt = np.zeros(len(verts))
    for k in range(3):
        np.add.at(local, f2[:, k], elen[:, k])
        np.add.at(cnt, f2[:, k], 1.0)
    local /= np.maximum(cnt, 1)
    d = rng.normal(size=verts.shape)
    d -= (d * normals).sum(1, keepdims=True) * normals
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    amount = cfg.jitter * local * rng.uniform(0.0, 1.0, len(verts))
    verts = verts + d * amount[:, None] + normals * (cfg.scan_noise * rng.normal(size=len(verts)))[:, None]
    # A scanner sees no mouth or eye sockets: drop them (Anny's throat cavity follows the head
    # bone and can poke out of the neck when the head turns), then the unused vertices.
    keep = ~geom.interior[src]
    f2, t2, b2, src = f2[keep], t2[keep], b2[keep], src[keep]
    used_v, f2 = np.unique(f2, return_inverse=True)
    used_t, t2 = np.unique(t2, return_inverse=True)
    return ScanMesh(
        vertices=verts[used_v],
        uv=uv[used_t],
        faces=f2.reshape(-1, 3),
        uv_faces=t2.reshape(-1, 3),
        parent=src.astype(np.int64),
        bary=b2.mean(1),
    )
