"""Assembly of the linearised crankshaft model: M, C, K in the docs/model.md coordinates.

Generalised coordinates (SI): ``u_n1, u_n2`` radial and ``u_t1, u_t2``
tangential bending of the two cranks (m), ``phi_L, phi_P`` torsion of the
flywheel- and pulley-side stations (rad, deviations from the nominal angle
theta), then one angle per damper ring (``phi_TVD``, ``phi_TVD2``).

The equations are ``M q'' + C q' + K q = Q(t)``; the shaft stiffness is
``T' K_s T`` with ``s = (u_n1, u_n2, u_t1, u_t2, phi_L - phi_P)`` (paper eq. 2),
and the mass matrix carries the inertial coupling ``m_w R`` between ``phi_L``
and each ``u_t`` (docs/model.md). Assembly is separate from analysis
(:mod:`crank_sim.modal`) and from time integration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg

from crank_sim.faults import apply_model_faults
from crank_sim.parameters import DAMPER_TYPES, ParameterError, Parameters

SHAFT_DOFS = ("u_n1", "u_n2", "phi_L", "u_t1", "u_t2", "phi_P")
RING_DOFS = {"none": (), "rubber": ("phi_TVD",), "viscous": ("phi_TVD",),
             "wideband": ("phi_TVD", "phi_TVD2")}
UNITS = {"u": "m", "phi": "rad"}

_RADIAL_KEYS = ("k_nn11", "k_nn12", "k_nn22")
_TANGENTIAL_KEYS = ("k_tt11", "k_tt12", "k_tt22", "k_t1th", "k_t2th", "k_thth")


def dof_unit(name: str) -> str:
    """Unit of a generalised coordinate: 'm' for bending, 'rad' for angles."""
    return UNITS[name.split("_")[0]]


@dataclass(frozen=True)
class CrankModel:
    """An assembled linear model ``M q'' + C q' + K q = Q``.

    Attributes:
        dofs: coordinate names in matrix order.
        M, C, K: (n, n) mass [kg, kg m, kg m^2], damping and stiffness matrices.
        rigid: (n,) rigid-rotation vector (1 on every angle, 0 on bending); a
            nominal angular acceleration a gives the inertial load ``-a M rigid``.
        boundary: 'driveline' (flywheel tied to the dyno) or 'free'.
        coupling: whether the bending-torsional coupling terms are present.
        damper: damper type.
    """

    dofs: tuple[str, ...]
    M: np.ndarray
    C: np.ndarray
    K: np.ndarray
    rigid: np.ndarray
    boundary: str
    coupling: bool
    damper: str

    @property
    def ndof(self) -> int:
        return len(self.dofs)

    def index(self, name: str) -> int:
        return self.dofs.index(name)

    def rigid_projector(self) -> np.ndarray:
        """Basis P (n x n-1) of the M-orthogonal complement of the rigid rotation.

        Used for the free-free variant: ``q = P y`` carries no rigid-body motion
        and ``P' Q`` drops the part of the load that only accelerates the
        (speed-controlled) nominal rotation.
        """
        mr = self.M @ self.rigid
        # Null space of (M r)': every q with r' M q = 0.
        return linalg.null_space(mr[None, :])


def shaft_stiffness_matrix(p: Parameters, coupling: bool = True) -> np.ndarray:
    """The 5 x 5 shaft stiffness K_s of paper eq. 2 (N/m, N/rad, N m/rad).

    Order ``(u_n1, u_n2, u_t1, u_t2, theta_s)``, with ``theta_s = phi_L - phi_P``.
    With ``coupling=False`` the elastic coupling ``k_t1th, k_t2th`` is zero.
    """
    c1, c2 = (p["k_t1th"], p["k_t2th"]) if coupling else (0.0, 0.0)
    return np.array([
        [p["k_nn11"], -p["k_nn12"], 0.0, 0.0, 0.0],
        [-p["k_nn12"], p["k_nn22"], 0.0, 0.0, 0.0],
        [0.0, 0.0, p["k_tt11"], -p["k_tt12"], c1],
        [0.0, 0.0, -p["k_tt12"], p["k_tt22"], c2],
        [0.0, 0.0, c1, c2, p["k_thth"]],
    ])


def check_shaft_stiffness(k_s: np.ndarray) -> None:
    """Raise ParameterError naming the keys if K_s is not positive definite."""
    for rows, keys in (((0, 1), _RADIAL_KEYS), ((2, 3, 4), _TANGENTIAL_KEYS)):
        block = k_s[np.ix_(rows, rows)]
        try:
            np.linalg.cholesky(block)
        except np.linalg.LinAlgError:
            eig = np.linalg.eigvalsh(block).min()
            raise ParameterError(
                "shaft stiffness K_s is not positive definite (smallest eigenvalue "
                f"{eig:.3g}); check {', '.join(keys)}: each diagonal term must exceed "
                "the coupling it carries (e.g. k_nn12^2 < k_nn11 k_nn22)"
            ) from None


def _shaft_transform() -> np.ndarray:
    """T (5 x 6) with s = T q_shaft for q_shaft in SHAFT_DOFS order."""
    t = np.zeros((5, 6))
    t[0, 0] = t[1, 1] = t[2, 3] = t[3, 4] = 1.0
    t[4, 2], t[4, 5] = 1.0, -1.0
    return t


def modal_damping_matrix(m: np.ndarray, k: np.ndarray, zeta: float) -> np.ndarray:
    """C with damping ratio ``zeta`` in every mode of (M, K): 2 zeta M Phi diag(w) Phi' M.

    For one ratio in all modes this is the matrix function
    ``2 zeta M sqrt(M^-1 K)``, independent of how repeated modes are chosen;
    zero-frequency (rigid) modes get no damping.
    """
    w2, phi = linalg.eigh(k, m)  # phi' M phi = I
    w = np.sqrt(np.clip(w2, 0.0, None))
    mp = m @ phi
    c = mp @ np.diag(2.0 * zeta * w) @ mp.T
    return 0.5 * (c + c.T)


def _tie(mat: np.ndarray, i: int, j: int, value: float) -> None:
    """Add a two-node element ``value (q_i - q_j)^2 / 2`` to ``mat``."""
    mat[i, i] += value
    mat[j, j] += value
    mat[i, j] -= value
    mat[j, i] -= value


def assemble(
    p: Parameters, *, coupling: bool | None = None, damper: str | None = None,
    boundary: str | None = None,
) -> CrankModel:
    """Assemble the crankshaft model from parameters.

    ``coupling``, ``damper`` and ``boundary`` override the parameter values
    ``coupling``, ``damper`` and ``boundary``. Raises ParameterError naming the
    keys when the configuration is not physical. Model-side faults
    (:func:`crank_sim.faults.apply_model_faults`) are applied first.
    """
    p = apply_model_faults(p)
    coupling = bool(p["coupling"]) if coupling is None else coupling
    damper = p["damper"] if damper is None else damper
    boundary = p["boundary"] if boundary is None else boundary
    if damper not in DAMPER_TYPES:
        raise ParameterError(f"damper '{damper}' unknown; allowed one of {', '.join(DAMPER_TYPES)}")
    values = np.array([v for v in p.values.values() if isinstance(v, float)])
    if not np.all(np.isfinite(values)):
        bad = [k for k, v in p.values.items() if isinstance(v, float) and not np.isfinite(v)]
        raise ParameterError(f"non-finite parameter values: {', '.join(bad)}")

    k_s = shaft_stiffness_matrix(p, coupling)
    check_shaft_stiffness(k_s)
    rings = RING_DOFS[damper]
    dofs = SHAFT_DOFS + rings
    n = len(dofs)
    iL, iP = dofs.index("phi_L"), dofs.index("phi_P")

    m_w, r = p["m_w"], p["R"]
    M = np.zeros((n, n))
    M[0, 0] = M[1, 1] = M[3, 3] = M[4, 4] = m_w
    M[iL, iL] = p["I_kL"] + 2.0 * m_w * r**2
    M[iP, iP] = p["I_kP"]
    if coupling:
        M[iL, 3] = M[3, iL] = M[iL, 4] = M[4, iL] = m_w * r

    K = np.zeros((n, n))
    t = _shaft_transform()
    K[:6, :6] = t.T @ k_s @ t

    C = np.zeros((n, n))
    if p["damping_model"] == "modal":
        C[:6, :6] = modal_damping_matrix(M[:6, :6], K[:6, :6], p["zeta_s"])
    else:
        C[:6, :6] = p["rayleigh_alpha"] * M[:6, :6] + p["rayleigh_beta"] * K[:6, :6]

    ring_props = {
        "rubber": [("I_TVD", p["k_TVD"], p["c_TVD"])],
        "viscous": [("I_TVD", 0.0, p["c_visc"])],
        "wideband": [("I_TVD", p["k_TVD"], p["c_TVD"]), ("I_TVD2", p["k_TVD2"], p["c_TVD2"])],
    }.get(damper, [])
    for name, (inertia_key, k_ring, c_ring) in zip(rings, ring_props, strict=True):
        i = dofs.index(name)
        M[i, i] = p[inertia_key]
        _tie(K, i, iP, k_ring)
        _tie(C, i, iP, c_ring)

    if boundary == "driveline":
        if p["k_d"] <= 0.0:
            raise ParameterError(
                "k_d = 0 with boundary 'driveline' leaves the crankshaft free to drift away "
                "from the dynamometer; set k_d > 0 (allowed (0, 1e+09] N m/rad) or use "
                "boundary 'free'")
        K[iL, iL] += p["k_d"]
        C[iL, iL] += p["c_d"]

    rigid = np.array([1.0 if d.startswith("phi") else 0.0 for d in dofs])
    return CrankModel(dofs, M, C, K, rigid, boundary, coupling, damper)
