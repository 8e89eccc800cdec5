"""Geometry helpers shared by the body, the synthetic subjects, registration and refinement:
the Z-up -> Y-up rotation, a mesh's vertex adjacency and its uniform Laplacian."""

from __future__ import annotations

import numpy as np

# Z-up (Anny, most scanners) to diffav's Y-up world: (x, y, z) -> (x, z, -y), a proper rotation
# (-90 degrees about X). Column vectors: R @ v; rows of an (N, 3) array: V @ R.T.
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def edge_pairs(faces: np.ndarray) -> np.ndarray:
    """(E, 2) int64 directed vertex pairs (i, j), one per mesh edge direction, sorted and unique:
    faces (F, 3) -> every edge of every triangle, both ways."""
    f = np.asarray(faces, np.int64)
    i = np.concatenate([f[:, 0], f[:, 1], f[:, 2], f[:, 1], f[:, 2], f[:, 0]])
    j = np.concatenate([f[:, 1], f[:, 2], f[:, 0], f[:, 0], f[:, 1], f[:, 2]])
    return unique_pairs(i, j)


def unique_pairs(a: np.ndarray, b: np.ndarray, return_inverse: bool = False):
    """The distinct rows of the (N, 2) int64 array ``[a, b]``, in the order (and with the inverse)
    of ``np.unique(np.stack([a, b], 1), axis=0, return_inverse=...)``, through one 1-D unique of
    ``a * (max b + 1) + b``: numpy's unique over rows sorts a structured view, which took 245 ms
    for the body's 164 000 edge directions (this: 10 ms). a, b: (N,) non-negative integers."""
    a, b = np.asarray(a, np.int64).ravel(), np.asarray(b, np.int64).ravel()
    if a.size == 0 or min(a.min(), b.min()) < 0:  # nothing to pack, or keys that would not pack
        return np.unique(np.stack([a, b], 1), axis=0, return_inverse=return_inverse)
    m = int(b.max()) + 1
    out = np.unique(a * m + b, return_inverse=return_inverse)
    keys, inverse = out if return_inverse else (out, None)
    rows = np.stack([keys // m, keys % m], 1)
    return (rows, inverse.ravel()) if return_inverse else rows


def vertex_adjacency(faces: np.ndarray, num_vertices: int):
    """(V, V) scipy CSR matrix with 1 where two vertices share an edge (once per edge)."""
    import scipy.sparse as sps

    p = edge_pairs(faces)
    return sps.csr_matrix((np.ones(len(p)), (p[:, 0], p[:, 1])), shape=(num_vertices, num_vertices))


def uniform_laplacian(faces: np.ndarray, num_vertices: int):
    """(V, V) torch sparse float32 L with (L x)_i = x_i - mean of x over i's neighbours."""
    import torch

    pairs = edge_pairs(faces)
    deg = np.bincount(pairs[:, 0], minlength=num_vertices).astype(np.float64)
    vals = -1.0 / np.maximum(deg[pairs[:, 0]], 1)
    rows = np.concatenate([pairs[:, 0], np.arange(num_vertices)])
    cols = np.concatenate([pairs[:, 1], np.arange(num_vertices)])
    data = np.concatenate([vals, np.ones(num_vertices)])
    return torch.sparse_coo_tensor(np.stack([rows, cols]), torch.tensor(data, dtype=torch.float32), (num_vertices, num_vertices),
                                   check_invariants=False).coalesce()
