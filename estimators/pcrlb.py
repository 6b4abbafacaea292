"""Posterior Cramér-Rao lower bound (PCRLB) of the slaves' position, batched over vehicles.

Tichavský, Muravchik and Nehorai (1998), "Posterior Cramér-Rao bounds for discrete-time nonlinear
filtering": the Fisher information ``J_k`` of node ``k`` obeys

    J_{k+1} = D22 - D21 (J_k + D11)^-1 D12,

with, for additive Gaussian process noise ``x_{k+1} = f(x_k) + w_k`` (``w_k ~ N(0, Q_k)``) and
measurements ``z = h(x) + v`` (``v ~ N(0, R)``): ``D11 = E[F^T Q^-1 F]``, ``D12 = D21^T =
-E[F^T] Q^-1``, ``D22 = Q^-1 + E[H^T R^-1 H]``. The slave's process model is eq. (2) with the
heading as an input, so ``F = F_x = I`` (eq. 11 reduced to position) and ``Q_k = F_u Q F_u^T``
(eq. 10, the :class:`~estimators.Motion` covariance); by the matrix inversion lemma

    J_{k+1} = (Q_k + J_k^-1)^-1 + E[H^T R^-1 H],

which needs no ``Q_k^-1`` (a motion may be noise-free). ``J_0 = P_0^-1``, the prior's inverse.
Every estimator's mean squared position error at node ``k`` is at least ``trace(J_k^-1)``; the
bound reported as an RMSE is ``sqrt(trace(J_k^-1))`` m.

The expectation over the truth is the Monte Carlo average: the measurement information is
evaluated along each true trajectory, at the true position relative to the position the master
broadcast (eq. 7's Jacobian at the truth, not at an estimate), and only for the ranges actually
received (the mask). Averaging ``trace(J_k^-1)`` over the Monte Carlo truths gives the reported
bound.

Modelling choices, stated because they matter:

- **Range models.** One range slot contributes ``a a^T`` with ``a = e / (r sigma_r)``, ``e`` the
  horizontal vector from the broadcast master position to the slave at reception (eq. 4) and
  ``r`` the slant range. The squared-range model of eq. (5) with ``sigma_{r^2} = 2 r sigma_r``
  has ``H = 2 e^T`` and carries exactly the same information at the truth, so the bound does not
  depend on ``range_model``.
- **Paired ranges (eq. 4-5).** The paired model feeds each ping to two nodes, but it is one
  measurement with one noise draw: it carries its information once. The bound counts every
  received ping once, at the step where it was received; pass the raw (unpaired) ranges.
- **Reception between nodes.** A ping heard a ``fraction`` ``alpha`` of the way through step
  ``k -> k + 1`` measures the slave at ``x_rx = (1 - alpha) x_k + alpha x_{k+1}`` (exact when the
  step is one constant-velocity sub-step, as in the paper preset), as the estimators model it
  (:func:`estimators.models.receiver_node`; the filters with a delayed state). With
  ``Ranges.fraction < 1`` the bound uses that two-adjacent-state measurement: with Jacobians
  ``(1 - alpha) a`` and ``alpha a`` on ``x_k`` and ``x_{k+1}``, ``D11 = Q^-1 + sum (1 - alpha)^2
  a a^T``, ``D12 = -Q^-1 + sum alpha (1 - alpha) a a^T``, ``D22 = Q^-1 + sum alpha^2 a a^T``. At
  ``alpha = 1`` the range is a measurement of the node, with the offset taken as known.

**Bias parameters.** The per-episode constant biases ``theta`` (:class:`BiasParameters`, any
subset of ``(beta, kappa, rho)``) join the state ``(x, theta)``:

    x_{k+1} = x_k + g(theta) + w_k,  g = (1 + kappa) R(beta) Gamma_k,  theta_{k+1} = theta_k + eps_k  (A1)
    z = h(x, theta) + v = (1 + rho) sqrt(|x - (1 + kappa) R(beta) o - a|^2 + dz^2) + v              (A2)

with ``R`` the counter-clockwise rotation, ``o`` the slot's ``offset``, ``a`` its ``anchor``,
``eps_k ~ N(0, Q_theta)`` (default 0: constant). With ``F = [I, dg/dtheta; 0, I]`` and ``H = [dh/dx,
dh/dtheta]`` the same inversion lemma gives, with no inverse of the (singular) process noise,

    J_{k+1} = (F J_k^-1 F^T + blockdiag(Q_k, Q_theta))^-1 + E[H^T R^-1 H].                          (A3)

Between nodes (constant ``theta``) the joint information of ``(x_k, x_{k+1}, theta)`` adds
``[-I, I, -dg/dtheta]^T Q_k^-1 [...]`` and the rows ``[(1 - alpha) a, alpha a, dh/dtheta]`` (eq. A2
with ``o = 0`` at the interpolated receiver) to ``J_k``, and ``x_k`` is eliminated by its Schur
complement (eq. A4). A random-walk ``theta`` is not combined with it: ``theta_k`` and ``theta_{k+1}``
would both enter that joint information, which then needs ``Q_theta^-1``, singular whenever a
parameter is constant.

**Master drift.** A master's broadcast position is off by its drift ``d`` times the distance it
broadcasts it has travelled, ``s`` (:class:`estimators.biases.BiasModel`'s ``master_drift``):
with ``drift_sigma`` each master's ``d ~ N(0, drift_sigma^2 I)`` joins the state as two more
constants, and a slot of master ``m`` adds ``s a`` to its columns (``a`` the slot's gradient in the
position, eq. A2 with ``a - d s`` for ``a``). These columns are evaluated at the broadcast anchor,
``d = 0`` (datasets do not record the true ``d``; it moves the anchor by ``d s``, a few metres,
against ranges of hundreds of metres).

``F`` and ``H`` are evaluated at the true ``theta`` and true positions, as the white-noise
Jacobians are, and at the measured ``Gamma_k`` (``Motion.displacement``): in eq. A1 the measured
displacement is the known input the transition density is conditioned on (the estimators get the
same one), and its difference from the noise-free displacement is ``w_k`` itself. The position
bound is the position block of ``J_k^-1``, the inverse of the Schur complement of the parameters'
block, so it is never below the bound with ``theta`` known; a parameter whose prior sigma is 0 is
known: it enters the models at its true value and leaves the state. With every parameter known and
zero, or none enabled, the bound is the white-noise one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimators.biases import PARAMETERS, BiasModel, slot_master
from estimators.ekf import corrected_motion
from estimators.measurements import Fixes, Motion, Ranges, finite_array, is_count
from estimators.models import slot_residuals

"""The bias parameters ``theta = (beta, kappa, rho)``, in the order the state holds them."""


@dataclass(frozen=True)
class BiasParameters:
    """The per-episode biases ``theta`` augmented to the state: a subset of :data:`PARAMETERS`,
    and with ``drift_sigma`` the masters' drift constants after them.

    ``beta`` (rad) corrects the heading, ``kappa`` the DVL scale, ``rho`` the range scale (eq. A1,
    A2 of the module docstring). In the environment ``beta = -b`` (compass bias ``b``), ``kappa =
    1 / (1 + s) - 1`` (DVL scale error ``s``), ``rho = c_a / c - 1`` (assumed over true sound
    speed), with prior sigmas ``heading_bias_sigma``, ``dvl_scale_bias_sigma`` and
    ``sound_speed_error / sqrt(3)``.

    Attributes:
        enabled: names from :data:`PARAMETERS`, in that order.
        prior_sigma: ``(p,)`` standard deviations of the zero-mean prior, >= 0; a parameter with 0
            is known exactly: its true value enters the models, but it is not estimated.
        truth: ``(B, p)`` true values, where the Jacobians are evaluated.
        walk_sigma: ``(p,)`` per-step standard deviations of a random walk ``theta_{k+1} = theta_k
            + eps_k``; ``None``: constant (zero walk).
        drift_sigma: m per m, the prior sigma of each axis of each master's drift (``0``: none;
            the module docstring's *Master drift*); its ``2 masters`` constants follow ``theta``.
        masters: the number of masters (range slot ``j`` is master ``j % masters``'s).
    """

    enabled: tuple[str, ...]
    prior_sigma: tuple[float, ...]
    truth: np.ndarray
    walk_sigma: tuple[float, ...] | None = None
    drift_sigma: float = 0.0
    masters: int = 1

    def __post_init__(self) -> None:
        enabled = tuple(self.enabled)
        if enabled != tuple(name for name in PARAMETERS if name in enabled) or len(set(enabled)) != len(enabled):
            raise ValueError(f"enabled: must be distinct names of {PARAMETERS}, in that order, got {enabled}")
        p = len(enabled)
        sigma = finite_array("prior_sigma", self.prior_sigma, (p,))
        walk = finite_array("walk_sigma", np.zeros(p) if self.walk_sigma is None else self.walk_sigma, (p,))
        if np.any(sigma < 0) or np.any(walk < 0):
            raise ValueError("prior_sigma, walk_sigma: must be >= 0")
        if np.any((sigma == 0) & (walk > 0)):
            raise ValueError("walk_sigma: a parameter known exactly (prior_sigma 0) cannot walk")
        if not (np.isfinite(self.drift_sigma) and self.drift_sigma >= 0):
            raise ValueError(f"drift_sigma: must be a finite number >= 0, got {self.drift_sigma!r}")
        if not (is_count(self.masters) and self.masters >= 1):
            raise ValueError(f"masters: must be an integer >= 1, got {self.masters!r}")
        object.__setattr__(self, "enabled", enabled)
        object.__setattr__(self, "prior_sigma", tuple(sigma.tolist()))
        object.__setattr__(self, "walk_sigma", tuple(walk.tolist()))
        object.__setattr__(self, "truth", finite_array("truth", self.truth, (None, p)))

    @classmethod
    def none(cls, batch: int) -> BiasParameters:
        """No parameter: the white-noise model."""
        return cls((), (), np.zeros((batch, 0)))

    @property
    def batch(self) -> int:
        return self.truth.shape[0]

    @property
    def free(self) -> list[int]:
        """Indices into :attr:`enabled` of the estimated parameters (prior sigma > 0)."""
        return [i for i, sigma in enumerate(self.prior_sigma) if sigma > 0]

    @property
    def theta(self) -> np.ndarray:
        """``(B, 3)`` true ``(beta, kappa, rho)``, zero where not enabled."""
        out = np.zeros((self.batch, len(PARAMETERS)))
        out[:, [PARAMETERS.index(name) for name in self.enabled]] = self.truth
        return out

    @property
    def columns(self) -> list[int]:
        """Indices into ``(beta, kappa, rho)`` of the estimated parameters."""
        return [PARAMETERS.index(self.enabled[i]) for i in self.free]

    @property
    def drifts(self) -> int:
        """The number of drift constants in the state, ``2 masters`` (0 without drift)."""
        return 2 * self.masters if self.drift_sigma > 0 else 0

    def drift_jacobian(self, gradient: np.ndarray, ranges: Ranges) -> np.ndarray:
        """``(B, J, drifts)``: each slot's gradient in its master's drift, ``s a`` (``gradient``
        ``(B, J, 2)``, the slots' gradients ``a`` in the position)."""
        out = np.zeros(gradient.shape[:2] + (self.drifts,))
        for j in range(ranges.slots if self.drifts else 0):
            m = slot_master(j, self.masters)
            out[:, j, 2 * m : 2 * m + 2] = ranges.travelled[:, j, None] * gradient[:, j]
        return out


ALL_PARAMETERS = BiasModel(1.0, 1.0, 1.0)  #: every parameter in theta, so the shared models give all columns


def process_jacobian(motion: Motion, theta: np.ndarray) -> np.ndarray:
    """``(B, 2, 3)`` m, ``dg/d(beta, kappa, rho)`` of ``g = (1 + kappa) R(beta) Gamma`` (eq. A1) at
    the true ``(B, 3)`` ``theta`` and the measured ``Gamma`` (:func:`estimators.ekf.corrected_motion`)."""
    return corrected_motion(theta, motion.displacement, ALL_PARAMETERS)[1]


def range_jacobian(receivers: np.ndarray, offset: np.ndarray, theta: np.ndarray, ranges: Ranges) -> np.ndarray:
    """``(B, J, 5)``, the gradient of the range model (eq. A2) over its sigma in ``(x, y, beta,
    kappa, rho)`` of every slot (zero where masked), at the true ``(B, J, 2)`` ``receivers`` ``X``,
    with ``(B, J, 2)`` ``offset`` ``o`` and the true ``(B, 3)`` ``theta``: the compiled gradient
    of the estimators' range model (:func:`estimators.models.slot_residuals`, slant ranges).
    """
    receivers = finite_array("receivers", receivers, (ranges.batch, ranges.slots, 2))
    offset = np.ascontiguousarray(offset, float)
    fields = (ranges.range, ranges.sigma, ranges.anchor, ranges.depth_difference, offset, ranges.travelled)
    jacobian = np.empty((ranges.batch, ranges.slots, 2 + len(PARAMETERS)))
    for j in range(ranges.slots):
        state = np.concatenate([receivers[:, j], theta], 1)
        jacobian[:, j] = slot_residuals(state, ALL_PARAMETERS.index, -1, fields, j, False)[1]
    return np.where(ranges.mask[..., None], jacobian, 0.0)


def outer(a: np.ndarray, weight: np.ndarray | float = 1.0, c: np.ndarray | None = None) -> np.ndarray:
    """``(B, n, m)``, ``sum_j weight_j a_j c_j^T`` over the slots of ``(B, J, n)`` ``a`` and
    ``(B, J, m)`` ``c`` (default ``a``)."""
    return np.einsum("bj,bji,bjk->bik", np.broadcast_to(weight, a.shape[:2]), a, a if c is None else c)


def fix_information(fixes: Fixes) -> np.ndarray:
    """``(B, 2, 2)`` m^-2, ``R^-1`` of each received position fix (``H = I``), zero where none."""
    return np.where(fixes.mask[:, None, None], np.linalg.inv(fixes.covariance), 0.0)


class PosteriorCRLB:
    """Recursive PCRLB of the slaves' positions (and bias parameters) along known true trajectories.

    Parameters:
        prior_cov: ``(B, 2, 2)`` m^2, covariance of the node-0 position prior.
        truth: ``(B, 2)`` m, true node-0 positions (needed for ranges heard between nodes).
        parameters: the bias parameters augmented to the state; ``None``: the white-noise model.
            ``J_0 = blockdiag(P_0, diag(prior_sigma^2))^-1`` over the estimated ones.

    Attributes:
        information: ``(B, 2 + m, 2 + m)``, ``J_k`` of the newest node's position and the ``m``
            estimated parameters (:attr:`BiasParameters.free`).
        truth: ``(B, 2)`` m, the newest node's true positions.
    """

    def __init__(self, prior_cov, truth: np.ndarray | None = None, parameters: BiasParameters | None = None) -> None:
        cov = finite_array("prior_cov", prior_cov, (None, 2, 2))
        self.parameters = BiasParameters.none(len(cov)) if parameters is None else parameters
        if self.parameters.batch != len(cov):
            raise ValueError(f"parameters: batch size {self.parameters.batch} does not match the prior's {len(cov)}")
        given, free, drifts = self.parameters, self.parameters.free, self.parameters.drifts
        self._theta = given.theta
        self._columns = given.columns
        self._walk = np.diag(np.concatenate([np.square(given.walk_sigma)[free], np.zeros(drifts)]))
        prior = np.square(np.concatenate([np.asarray(given.prior_sigma)[free], np.full(drifts, given.drift_sigma)]))
        joint = np.zeros((len(cov), 2 + len(prior), 2 + len(prior)))
        joint[:, :2, :2] = cov
        joint[:, 2:, 2:] = np.diag(prior)
        self.information = np.linalg.inv(joint)
        self.truth = None if truth is None else finite_array("truth", truth, (len(cov), 2))

    @property
    def batch(self) -> int:
        return self.information.shape[0]

    @property
    def joint_covariance(self) -> np.ndarray:
        """``(B, 2 + p + d, 2 + p + d)``, ``J_k^-1`` over the position, every enabled parameter (zero
        rows and columns for those known exactly) and the ``d`` drift constants: the lower bound on
        the joint error covariance."""
        inverse = np.linalg.inv(self.information)
        p, d = len(self.parameters.enabled), self.parameters.drifts
        index = np.array([0, 1] + [2 + i for i in self.parameters.free] + [2 + p + i for i in range(d)])
        out = np.zeros((self.batch, 2 + p + d, 2 + p + d))
        out[:, index[:, None], index] = inverse
        return out

    @property
    def covariance(self) -> np.ndarray:
        """``(B, 2, 2)`` m^2, the position block of ``J_k^-1`` (the inverse of the Schur complement
        of the parameters' block): the lower bound on the position error covariance."""
        return self.joint_covariance[:, :2, :2]

    @property
    def rmse(self) -> np.ndarray:
        """``(B,)`` m, ``sqrt(trace)`` of :attr:`covariance`: the bound on the position RMSE."""
        return np.sqrt(np.trace(self.covariance, axis1=1, axis2=2))

    @property
    def parameter_rmse(self) -> np.ndarray:
        """``(B, p + d)``, the bound on the RMSE of each enabled parameter and drift constant (its
        units; 0 where known)."""
        return np.sqrt(np.diagonal(self.joint_covariance, axis1=1, axis2=2)[:, 2:])

    def step(
        self,
        motion: Motion,
        truth: np.ndarray,
        ranges: Ranges | None = None,
        fixes: Fixes | None = None,
    ) -> np.ndarray:
        """Add node ``k + 1`` at the true ``(B, 2)`` positions ``truth``, reached by ``motion``
        (its covariance is ``Q_k``), with the measurements received in the step; return ``J_{k+1}``.

        Ranges received part-way through the step (``ranges.fraction < 1``) are measurements of
        the slave between the two nodes (this needs the node-0 ``truth`` at construction); at
        ``fraction = 1`` they are measurements of the node, their ``offset`` known.
        """
        for name, data in (("motion", motion), ("ranges", ranges), ("fixes", fixes)):
            if data is not None and data.batch != self.batch:
                raise ValueError(f"{name}: batch size {data.batch} does not match the bound's {self.batch}")
        truth = finite_array("truth", truth, (self.batch, 2))
        g = process_jacobian(motion, self._theta)[:, :, self._columns]  # dg/dtheta, (B, 2, m)
        g = np.concatenate([g, np.zeros((self.batch, 2, self.parameters.drifts))], 2)  # the drift does not move it
        if ranges is None or np.all(ranges.fraction == 1.0):
            information = self._at_node(motion, g, truth, ranges)
        else:
            information = self._between_nodes(motion, g, truth, ranges)
        if fixes is not None:
            information[:, :2, :2] += fix_information(fixes)
        self.information = 0.5 * (information + np.swapaxes(information, 1, 2))
        self.truth = truth
        return self.information

    def _at_node(self, motion: Motion, g: np.ndarray, truth: np.ndarray, ranges: Ranges | None) -> np.ndarray:
        """``(F J_k^-1 F^T + blockdiag(Q_k, Q_theta))^-1 + H^T R^-1 H`` (eq. A3), ranges moved to
        the node with their ``offset`` (eq. A2)."""
        n = self.information.shape[1]
        f = np.broadcast_to(np.eye(n), self.information.shape).copy()
        f[:, :2, 2:] = g
        noise = np.zeros_like(self.information)
        noise[:, :2, :2] = motion.covariance
        noise[:, 2:, 2:] = self._walk
        information = np.linalg.inv(f @ np.linalg.inv(self.information) @ np.swapaxes(f, 1, 2) + noise)
        if ranges is not None:
            receivers = np.broadcast_to(truth[:, None], ranges.offset.shape)
            jacobian = self._range_jacobian(receivers, ranges.offset, ranges)
            information = information + outer(jacobian)
        return information

    def _range_jacobian(self, receivers: np.ndarray, offset: np.ndarray, ranges: Ranges) -> np.ndarray:
        """``(B, J, 2 + m + d)``: :func:`range_jacobian` in the position and the estimated
        parameters, then in the drift constants (:meth:`BiasParameters.drift_jacobian`)."""
        jacobian = range_jacobian(receivers, offset, self._theta, ranges)
        theta = jacobian[..., [2 + i for i in self._columns]]
        drift = self.parameters.drift_jacobian(jacobian[..., :2], ranges)
        return np.concatenate([jacobian[..., :2], theta, drift], -1)

    def _between_nodes(self, motion: Motion, g: np.ndarray, truth: np.ndarray, ranges: Ranges) -> np.ndarray:
        """``D22 - D21 (J_k + D11)^-1 D12`` over ``(x_{k+1}, theta)`` with ranges heard at
        ``ranges.fraction`` of the step (eq. A4; ``Q_k`` must be positive definite: a DVL/compass
        motion always is, and ``theta`` constant)."""
        if self.truth is None:
            raise ValueError("ranges.fraction < 1: needs the node-0 truth, PosteriorCRLB(prior_cov, truth=...)")
        if np.any(self._walk):
            raise ValueError("ranges.fraction < 1: cannot be combined with a random-walk theta (walk_sigma > 0)")
        alpha = ranges.fraction
        receivers = (1 - alpha[..., None]) * self.truth[:, None] + alpha[..., None] * truth[:, None]
        at_node = (alpha == 1.0)[..., None]  # received at the node: moved there by its offset, as in _at_node
        jacobian = self._range_jacobian(receivers, np.where(at_node, ranges.offset, 0.0), ranges)
        a, c = jacobian[..., :2], jacobian[..., 2:]
        q_inv = np.linalg.inv(motion.covariance)
        qg = q_inv @ g
        prior = self.information
        d11 = prior[:, :2, :2] + (q_inv + outer(a, (1 - alpha) ** 2))
        consecutive = -q_inv + outer(a, alpha * (1 - alpha))  # x_k - x_{k+1}
        d12 = np.concatenate([consecutive, prior[:, :2, 2:] + qg + outer(a, 1 - alpha, c)], 2)  # x_k - theta
        cross = -qg + outer(a, alpha, c)  # x_{k+1} - theta
        d22 = np.block(
            [
                [q_inv + outer(a, alpha**2), cross],
                [np.swapaxes(cross, 1, 2), prior[:, 2:, 2:] + np.swapaxes(g, 1, 2) @ qg + outer(c)],
            ]
        )
        return d22 - np.swapaxes(d12, 1, 2) @ np.linalg.solve(d11, d12)


def pcrlb_covariances(
    prior_cov,
    motions: list[Motion],
    truth: np.ndarray,
    ranges: list[Ranges] | None = None,
    parameters: BiasParameters | None = None,
) -> np.ndarray:
    """``(B, K + 1, 2 + p + d, 2 + p + d)``, the bound :attr:`PosteriorCRLB.joint_covariance` at
    nodes ``0 .. K`` of one run: position (m^2) first, then the ``p`` enabled ``parameters`` and
    their ``d`` drift constants (``(B, K + 1, 2, 2)`` without them).

    ``motions`` and ``ranges`` hold the ``K`` steps (the ranges received in step ``k``, moved to
    node ``k + 1``, or between the nodes where their ``fraction`` says so: see
    :meth:`PosteriorCRLB.step`); ``truth`` is ``(B, K + 1, 2)``, the true positions at the nodes.
    """
    truth = finite_array("truth", truth, (len(prior_cov), len(motions) + 1, 2))
    bound = PosteriorCRLB(prior_cov, truth[:, 0], parameters)
    out = [bound.joint_covariance]
    for k, motion in enumerate(motions):
        step_ranges = None if ranges is None else ranges[k]
        bound.step(motion, truth[:, k + 1], step_ranges)
        out.append(bound.joint_covariance)
    return np.stack(out, 1)
