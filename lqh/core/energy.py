"""The quadratic forms and l1 weights of docs/method.md §2, and the KKT certificate.

Every localized field minimises ``E(u) = u^T Q u + lam * sum_i w_i |u_i|``
subject to ``u_C = p``. This module builds ``Q`` and ``w`` for the four
(energy, discretization) pairs and measures optimality.

=============  ==============  ======================  ===========
energy         discretization  Q                       w
=============  ==============  ======================  ===========
harmonic       paper           L                       1
biharmonic     paper           L^T L                   1
harmonic       consistent      L                       m / A_c
biharmonic     consistent      A_c * L M^-1 L          m / A_c
=============  ==============  ======================  ===========

``consistent`` is the ``paper`` energy written on each connected component
scaled to unit area (``M~ = M / A_c``, with ``A_c`` the area of the vertex's
component; ``L`` is scale invariant), so ``lam`` means the same thing on any
remeshing or scaling of the same shape, whatever other components the file
holds. The operators are computed on the mesh scaled to unit bounding-box
diagonal, so the field is the same at any coordinate scale in
:data:`SCALE_RANGE`; a mesh outside it is refused in one line.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from lqh.errors import InputError, MeshError
from lqh.core.geometry import normalized
from lqh.core.mesh import check_memory, validate_mesh
from lqh.core.operators import cotangent_laplacian, laplacian_and_unit_mass, mass_matrix

# The one definition of each choice (the CLI, the app and the checks all use these); the first is the default.
ENERGIES = ("biharmonic", "harmonic")
DISCRETIZATIONS = ("consistent", "paper")


def check_choice(name, value, choices):
    if value not in choices:
        raise InputError(f"{name} must be one of {', '.join(choices)}; got {value!r}")
    return value


@dataclass
class Energy:
    """``Q`` (n,n) CSR symmetric PSD, ``w`` (n,) l1 weights, plus mesh facts.

    ``referenced`` marks vertices that belong to a face; the others are never
    part of a solve and stay at zero. ``component`` labels connected components
    and ``component_area`` holds the area of each (``area`` is their sum).
    """

    Q: sp.csr_matrix
    w: np.ndarray
    L: sp.csr_matrix
    m: np.ndarray
    area: float
    energy: str
    discretization: str
    referenced: np.ndarray
    component: np.ndarray
    n_components: int
    component_area: np.ndarray = None
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def n(self):
        return self.Q.shape[0]

    def area_at(self, vertices):
        """The total area of the components that hold ``vertices`` (each counted once)."""
        if self.component_area is None:
            return self.area
        comps = np.unique(self.component[np.asarray(vertices, dtype=np.int64)])
        return float(self.component_area[comps].sum()) if len(comps) else self.area


#: Peak bytes per (vertex + face) of :func:`build_energy`, measured with
#: tracemalloc on icospheres of 41k and 164k vertices (1041 and 728 bytes per
#: vertex at 2 faces per vertex), with ~10% headroom for the solve.
SETUP_BYTES_PER_ELEMENT = {"biharmonic": 380.0, "harmonic": 270.0}


def setup_bytes(n_vertices, n_faces, energy="biharmonic"):
    """Estimated peak memory (bytes) of setting up ``energy`` on a mesh of this size."""
    return SETUP_BYTES_PER_ELEMENT[energy] * (int(n_vertices) + int(n_faces))


def build_energy(V, F, energy="biharmonic", discretization="consistent", L=None, M=None):
    """Assemble :class:`Energy` for a mesh.

    Parameters
    ----------
    V : (n,3) float array
    F : (m,3) int array
    energy : {"harmonic", "biharmonic"}
    discretization : {"consistent", "paper"}
    L, M : optional precomputed operators (PSD cotangent Laplacian, Voronoi mass).

    Raises
    ------
    MeshError
        If the arrays fail :func:`lqh.core.mesh.validate_mesh` (non-finite
        coordinates, bad indices, zero-area, repeated or duplicate faces,
        non-manifold edges: the same checks as :func:`lqh.read_mesh`), or if
        the estimated set-up memory (:func:`setup_bytes`) exceeds the memory
        available (``MemAvailable``), before anything large is allocated.
    """
    check_choice("energy", energy, ENERGIES)
    check_choice("discretization", discretization, DISCRETIZATIONS)
    V, F = validate_mesh(V, F)            # skips the quality checks for arrays read_mesh already checked
    n = len(V)
    d = check_scale(V)
    check_memory(setup_bytes(n, len(F), energy),
                 f"setting up the {energy} energy of a mesh with {n:,} vertices and {len(F):,} faces")
    if L is None and M is None:
        L, m, d = laplacian_and_unit_mass(V, F)
    else:
        if L is None:
            L = cotangent_laplacian(V, F)
        if M is None:
            M = mass_matrix(V, F)
        m = np.asarray(M.diagonal(), dtype=np.float64) / d / d
    # Everything below uses the masses of the mesh scaled to unit bounding-box diagonal: the
    # energies depend on them only through ratios, and these stay of order one at any scale.
    referenced = np.zeros(n, dtype=bool)
    referenced[F.ravel()] = True
    ncomp, comp = connected_components(L, directed=False)
    comp_area = np.bincount(comp, weights=m, minlength=ncomp)     # each component's own area
    own = comp_area[comp]                                          # per vertex: its component's area
    inv_m = np.zeros(n)
    inv_m[m > 0] = own[m > 0] / m[m > 0]
    if energy == "harmonic":
        Q = L.copy()
    elif discretization == "paper":
        Q = (L.T @ L)
    else:
        Q = L @ sp.diags(inv_m) @ L          # each component's area folded into the diagonal: no pass over Q
    Q = sp.csr_matrix(Q)
    Q.sum_duplicates()
    Q.sort_indices()
    Q = _exactly_symmetric(Q)
    if discretization == "paper":
        w = np.ones(n)
    else:
        w = np.zeros(n)
        w[m > 0] = m[m > 0] / own[m > 0]
    w[~referenced] = 0.0
    if not (np.isfinite(Q.data).all() and np.isfinite(w).all()):
        raise MeshError("the mesh's operators are not finite (degenerate faces at this coordinate scale); "
                        "rescale the mesh or remove its degenerate faces")
    with np.errstate(over="ignore", under="ignore"):
        m_own = (m * d) * d
        comp_area = (comp_area * d) * d
    return Energy(Q=Q, w=w, L=L, m=m_own, area=float(comp_area.sum()), energy=energy,
                  discretization=discretization, referenced=referenced, component=comp, n_components=ncomp,
                  component_area=comp_area)


#: The bounding-box diagonals :func:`build_energy` accepts. Beyond them the
#: areas (the diagonal squared, and far smaller for small faces) leave the
#: range of float64 or lose their digits.
SCALE_RANGE = (1e-100, 1e100)


def check_scale(V):
    """The bounding-box diagonal of ``V``; MeshError outside :data:`SCALE_RANGE`."""
    _, d = normalized(V)
    lo, hi = SCALE_RANGE
    if not lo <= d <= hi:
        raise MeshError(f"the mesh's bounding-box diagonal is {d:.3g}; lqh works with diagonals from "
                        f"{lo:g} to {hi:g} (areas would not be representable in float64): rescale the mesh")
    return d


def _exactly_symmetric(Q):
    """``(Q + Q^T) / 2`` for a matrix that is symmetric up to rounding.

    Floating-point products can differ in the last bit between ``Q_ij`` and
    ``Q_ji``. When the pattern is symmetric (always, here) the transpose has
    the same index arrays, so the data are averaged in place: no sparse
    addition and no scaling pass over Q.
    """
    T = Q.T.tocsr()
    T.sort_indices()
    if np.array_equal(T.indptr, Q.indptr) and np.array_equal(T.indices, Q.indices):
        Q.data = 0.5 * (Q.data + T.data)
        return Q
    out = ((Q + T) * 0.5).tocsr()
    out.sort_indices()
    return out


def objective(Q, w, lam, u):
    """``u^T Q u + lam * sum w |u|`` over the whole mesh."""
    return float(u @ (Q @ u) + lam * np.dot(w, np.abs(u)))


def kkt_violation(g, u, lamw):
    """Per-vertex relative KKT violation (docs/method.md §3), for free vertices.

    g : gradient 2 Q u on those vertices, u : values, lamw : lam * w_i > 0.
    """
    nz = u != 0
    r = np.empty(len(u))
    r[nz] = np.abs(g[nz] + lamw[nz] * np.sign(u[nz])) / lamw[nz]
    r[~nz] = np.maximum(np.abs(g[~nz]) - lamw[~nz], 0.0) / lamw[~nz]
    return r


#: The unit roundoff of double precision, eps / 2.
UNIT_ROUNDOFF = np.finfo(np.float64).eps / 2


def rounding_gamma(k):
    """``gamma_k = k u / (1 - k u)`` (u the unit roundoff), per entry of ``k``: the bound on the
    relative error of a sum of ``k`` floating-point products (Higham, *Accuracy and Stability of
    Numerical Algorithms*, 2nd ed., Lemma 3.1 and eq. 3.5)."""
    ku = np.asarray(k, dtype=np.float64) * UNIT_ROUNDOFF
    return ku / (1.0 - ku)


def floor_gamma(Q):
    """Per row of ``Q``, the factor of the KKT rounding floor: ``gamma_{k_i + 2}``, k_i the row's entries.

    ``g_i = 2 (Q u)_i`` sums k_i products, so its computed value errs by up to
    ``gamma_{k_i} (|2Q| |u|)_i``. One more rounding comes from adding ``lam w_i sign(u_i)``
    (at most ``u |g_i|``, and ``|g_i| <= (|2Q| |u|)_i``), and one from ``u`` itself: the exact
    optimum rounded to doubles moves each ``g_i`` by up to ``u (|2Q| |u|)_i``. With
    ``gamma_{k_i} + 2u <= gamma_{k_i + 2}``, the rounded optimum passes the test of
    :func:`kkt_certificate` however its gradient is summed. See docs/method.md §3.
    """
    return rounding_gamma(np.diff(Q.indptr) + 2)


def floor_operators(Q, E=None):
    """``(|Q|, floor_gamma(Q))`` for :func:`kkt_certificate`, cached on the :class:`Energy` ``E`` when given."""
    hit = E._cache.get("floor") if E is not None else None
    if hit is None or hit[0] is not Q:
        hit = (Q, abs(Q), floor_gamma(Q))
        if E is not None:
            E._cache["floor"] = hit
    return hit[1], hit[2]


@dataclass(frozen=True)
class Certificate:
    """The whole-mesh KKT certificate of one field, relative to ``lam w_i`` like the residual.

    residual : the classic relative residual, ``max_i v_i / (lam w_i)`` (``v_i`` the violation).
    floor : the rounding floor, ``max_i f_i / (lam w_i)`` with ``f_i = gamma_{k_i+2} (|2Q| |u|)_i``:
        what rounding alone may leave of the residual at this field.
    beyond_floor : ``max_i max(v_i - f_i, 0) / (lam w_i)``, the residual beyond the floor; at most
        ``residual``.

    The field is certified to ``tol`` when ``beyond_floor <= tol``: every vertex's violation is
    within ``tol lam w_i`` plus its rounding floor. That holds whenever ``residual <= tol`` (the
    classic test); when only the floor makes it hold, ``by_floor(tol)`` says so.
    """

    residual: float
    floor: float
    beyond_floor: float

    def certifies(self, tol):
        return bool(self.beyond_floor <= tol)       # NaN certifies nothing

    def by_floor(self, tol):
        return self.certifies(tol) and not self.residual <= tol


def kkt_certificate(Q, w, lam, u, free, absQ=None, gamma=None):
    """The :class:`Certificate` of ``u`` on the whole mesh (one product with ``Q`` and one with ``|Q|``).

    ``absQ`` (``abs(Q)``) and ``gamma`` (:func:`floor_gamma` of Q) may be passed when cached.
    """
    if len(free) == 0:
        return Certificate(0.0, 0.0, 0.0)
    absQ = abs(Q) if absQ is None else absQ
    gamma = floor_gamma(Q) if gamma is None else gamma
    lw = lam * w[free]
    g, uf = 2.0 * (Q @ u)[free], u[free]
    v = np.where(uf != 0, np.abs(g + lw * np.sign(uf)), np.maximum(np.abs(g) - lw, 0.0))
    f = gamma[free] * (2.0 * (absQ @ np.abs(u))[free])
    return Certificate(float((v / lw).max()), float((f / lw).max()),
                       float((np.maximum(v - f, 0.0) / lw).max()))


def kkt_residual(Q, w, lam, u, free):
    """Relative KKT residual of the whole-mesh problem: max over free vertices.

    Parameters
    ----------
    Q : (n,n) sparse, w : (n,), lam : float, u : (n,), free : (k,) int indices.
    """
    if len(free) == 0:
        return 0.0
    g = 2.0 * (Q @ u)[free]
    return float(kkt_violation(g, u[free], lam * w[free]).max())
