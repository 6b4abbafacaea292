"""Each slave's observation pipeline: dead reckoning, EKF and MHE, all slaves in one batched call.

One estimation node per env step, at the step's end. The MHE window therefore spans ``window``
env steps (decision intervals; in the realistic preset one acoustic cycle each); the sub-steps
of a decision interval are dead-reckoned into that step's :class:`estimators.Motion`, and every
range heard during the interval is a measurement of the slave between the step's two nodes: when
it was heard (``fraction``) and the slave's own dead reckoning from there to the node
(``offset``, :class:`estimators.Ranges`). With ``paired`` (the paper's
model, eq. 4-5) every node also carries the previous node's ranges moved forward by the step's
dead reckoning, so each ping is used twice (at its own node and the next), as the paper does.

The realistic world's constant errors (compass bias, DVL scale factor, sound-speed error) are
estimated by the EKF and the MHE as bias parameters (:class:`estimators.BiasModel`) where the
configuration says so; for each error an estimator does not model, its covariance is added to
the estimator's inputs as if it were white (:func:`unmodelled_inputs`), so that the estimator is
not overconfident. Dead reckoning models none. The master's own navigation error is common to
all its pings. With ``estimate_master_drift`` (the default) the EKF and the MHE estimate each
master's drift rate from the distance it broadcasts with each ping (:class:`estimators.BiasModel`'s
``master_drift``). Otherwise it enters the range variance (:func:`unmodelled_inputs`: the
uncertainty the master broadcasts with each ping), and sets a floor on the slaves' accuracy.
Being common to every ping, it does not average out as the range variance assumes: the EKF's
and MHE's reported covariances then add it as a consider term (:func:`consider_variance`), so
that they stay honest about it, without changing the estimates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coop_auv_env.acoustic import range_scale_sigma
from coop_auv_env.config import EnvConfig
from estimators import (
    NO_BIASES,
    BiasModel,
    Constraints,
    DeadReckoning,
    ExtendedKalmanFilter,
    Motion,
    MovingHorizonEstimator,
    Ranges,
    make_backend,
    paired_ranges,
)
from estimators.geometry import information_added
from estimators.models import bias_covariance

ESTIMATORS = ("dr", "ekf", "mhe")


def range_slots(config: EnvConfig) -> int:
    """The MHE's range slots per node: one per master, two with ``paired`` (each ping reused at the next node)."""
    return config.n_masters * (2 if config.estimator.paired else 1)


def estimator_constraints(config: EnvConfig) -> Constraints:
    """The eq. (8) constraints the configuration switches on."""
    est, max_range = config.estimator, config.acoustic.max_range
    return Constraints(
        area=config.mission.area if est.constrain_area else None,
        noise_bound=est.noise_bound,
        max_range=max_range if est.constrain_max_range and np.isfinite(max_range) else None,
    )


def sensor_biases(config: EnvConfig) -> BiasModel:
    """Every constant error of the slaves' sensors and the masters' navigation, with its prior
    sigma (what the slaves know of them; the masters' drift: ``master_nav_drift / sqrt(2)`` per
    axis, as :class:`coop_auv_env.sensors.SensorBiases` draws it)."""
    sensors = config.sensors
    return BiasModel(
        sensors.heading_bias_sigma,
        sensors.dvl_scale_bias_sigma,
        range_scale_sigma(config.acoustic),
        master_drift=sensors.master_nav_drift / np.sqrt(2.0),
        masters=config.n_masters,
    )


def estimated_biases(config: EnvConfig) -> BiasModel:
    """The bias parameters the EKF and MHE estimate: the configured ones with a non-zero prior."""
    est, every = config.estimator, sensor_biases(config)
    return BiasModel(
        every.heading if est.estimate_heading_bias else 0.0,
        every.dvl_scale if est.estimate_dvl_scale else 0.0,
        every.range_scale if est.estimate_range_scale else 0.0,
        random_walk=est.bias_random_walk,
        master_drift=every.master_drift if est.estimate_master_drift else 0.0,
        masters=config.n_masters,
    )


def unmodelled_motion(motion: Motion, every: BiasModel, modelled: BiasModel) -> Motion:
    """``motion`` with the covariance of the DVL scale and compass biases in ``every`` but not in
    ``modelled`` added as white noise (:func:`estimators.models.bias_covariance`)."""
    sigma_scale = 0.0 if modelled.dvl_scale else every.dvl_scale
    sigma_heading = 0.0 if modelled.heading else every.heading
    if not (sigma_scale or sigma_heading):
        return motion
    return Motion(
        motion.displacement, motion.covariance + bias_covariance(motion.displacement, sigma_scale, sigma_heading)
    )


def broadcast_variance(travelled: np.ndarray, every: BiasModel) -> np.ndarray:
    """m^2 per axis, the navigation variance a master broadcasts with its ping after flying
    ``travelled`` m, ``(sigma_d s)^2`` (``sigma_d`` ``every``'s ``master_drift``)."""
    return np.square(every.master_drift * np.asarray(travelled))


def unmodelled_range_variance(
    distance: np.ndarray, travelled: np.ndarray, every: BiasModel, modelled: BiasModel
) -> np.ndarray:
    """m^2, of the broadcast shape of ``distance`` and ``travelled``: what the range errors of
    ``every`` that ``modelled`` does not estimate add to a range's variance, an unmodelled range
    scale error's ``(sigma_rho z)^2`` and an unmodelled master drift's :func:`broadcast_variance`
    (per axis, the most it adds along the line of sight)."""
    added = np.zeros(np.broadcast_shapes(np.shape(distance), np.shape(travelled)))
    if every.range_scale and not modelled.range_scale:
        added += (every.range_scale * np.asarray(distance)) ** 2
    if every.master_drift and not modelled.master_drift:
        added += broadcast_variance(travelled, every)
    return added


def unmodelled_inputs(motion: Motion, ranges: Ranges, every: BiasModel, modelled: BiasModel) -> tuple[Motion, Ranges]:
    """:func:`unmodelled_motion`, and ``ranges`` with :func:`unmodelled_range_variance` added to
    each range's variance."""
    added = unmodelled_range_variance(ranges.range, ranges.travelled, every, modelled)
    if added.any():
        ranges = Ranges._of_checked(**{**vars(ranges), "sigma": np.sqrt(ranges.sigma**2 + added)})
    return unmodelled_motion(motion, every, modelled), ranges


def consider_variance(navigation_variance: np.ndarray) -> np.ndarray:
    """m^2 per axis, ``(S,)``: the common-mode error a slave inherits from the masters whose
    broadcast navigation variances it last heard, ``(S, M)`` (NaN: never heard). Positioned
    relative to them, the slave's absolute error includes their navigation errors, independent
    between masters: their inverse-variance combination (Schmidt's consider covariance of an
    unobservable offset, in the limit of accurate ranges). 0 before any ping."""
    heard = np.isfinite(navigation_variance) & (navigation_variance > 0)
    information = np.divide(1.0, navigation_variance, out=np.zeros(navigation_variance.shape), where=heard).sum(axis=1)
    return np.divide(1.0, information, out=np.zeros(information.shape), where=information > 0)


@dataclass(frozen=True)
class Estimates:
    """Position estimates ``(S, 2)`` and covariances ``(S, 2, 2)`` by estimator name, per slave
    MHE ``status`` ``(S,)`` (:class:`estimators.SolveStatus`), gated range slots ``used``, the
    bias parameters ``(S, P)`` and their standard deviations by estimator (``ekf``, ``mhe``), and
    the range slots' normalized innovations squared ``nis`` ``(S, J)`` by estimator (``ekf``, and
    ``mhe``: its newest node's filter; NaN where nothing was heard; chi-square with 1 dof, mean 1,
    when consistent), and the ``information`` ``(S,)`` the last step's ranges added to the EKF,
    ``log det P^- - log det P^+`` of its position covariance (:func:`estimators.geometry.information_added`;
    its own, without the consider term; 0 with no range and before any step)."""

    mean: dict[str, np.ndarray]
    cov: dict[str, np.ndarray]
    status: np.ndarray
    used: np.ndarray
    parameters: dict[str, np.ndarray]
    parameter_sigma: dict[str, np.ndarray]
    nis: dict[str, np.ndarray]
    information: np.ndarray


class SlavePipeline:
    """DR, EKF and MHE of every slave, fed the same motions and ranges.

    Parameters:
        config: the environment configuration (its ``estimator`` section and the modem range).
    """

    def __init__(self, config: EnvConfig) -> None:
        self.config = config
        self.constraints = estimator_constraints(config)
        self.every, self.biases = sensor_biases(config), estimated_biases(config)
        self.backend = make_backend(config.estimator.backend)
        self.filters: dict[str, DeadReckoning | ExtendedKalmanFilter | MovingHorizonEstimator] = {}
        self.previous: Ranges | None = None
        #: m^2 per master, the navigation variance last heard (``(master_drift s)^2``; when the drift is not estimated)
        self.navigation_variance = np.zeros((0, config.n_masters))

    def reset(self, mean: np.ndarray, cov: np.ndarray) -> Estimates:
        """Start every estimator from the same prior (the GPS fix before diving)."""
        est = self.config.estimator
        self.filters = {
            "dr": DeadReckoning(mean, cov),
            "ekf": ExtendedKalmanFilter(
                mean,
                cov,
                range_model=est.range_model,
                gate=est.gate,
                readmit_after=est.readmit_after,
                biases=self.biases,
            ),
            "mhe": MovingHorizonEstimator(
                mean,
                cov,
                window=est.window,
                slots=range_slots(self.config),
                range_model=est.range_model,
                constraints=self.constraints,
                backend=self.backend,
                gate=est.gate,
                readmit_after=est.readmit_after,
                biases=self.biases,
                huber=est.huber,
            ),
        }
        self.previous = Ranges.empty(len(mean), self.config.n_masters)
        self.navigation_variance = np.full((len(mean), self.config.n_masters), np.nan)
        return self.estimates()

    def step(self, motion: Motion, ranges: Ranges) -> Estimates:
        """Feed one step's motion and the ranges heard in it (one slot per master) to every estimator."""
        if not self.biases.master_drift:  # the consider term's: what each heard master broadcast
            heard = broadcast_variance(ranges.travelled, self.every)
            self.navigation_variance = np.where(ranges.mask, heard, self.navigation_variance)
        if self.config.estimator.paired:
            ranges, self.previous = paired_ranges(ranges, self.previous, motion), ranges
        self.filters["dr"].step(unmodelled_motion(motion, self.every, NO_BIASES))
        motion, ranges = unmodelled_inputs(motion, ranges, self.every, self.biases)
        self.filters["ekf"].step(motion, ranges)
        self.filters["mhe"].step(motion, ranges)
        return self.estimates()

    def estimates(self) -> Estimates:
        mhe, ekf = self.filters["mhe"], self.filters["ekf"]
        augmented = {"ekf": ekf, "mhe": mhe}
        consider = 0.0  # with the drift estimated it is in the covariance already
        if not self.biases.master_drift:
            consider = consider_variance(self.navigation_variance)[:, None, None] * np.eye(2)
        return Estimates(
            mean={name: f.mean.copy() for name, f in self.filters.items()},
            cov={name: f.cov + consider if name in augmented else f.cov.copy() for name, f in self.filters.items()},
            status=mhe.status.copy(),
            used=mhe.used.copy(),
            parameters={name: f.parameters.copy() for name, f in augmented.items()},
            parameter_sigma={
                name: np.sqrt(np.diagonal(f.parameter_cov, axis1=1, axis2=2)) for name, f in augmented.items()
            },
            nis={
                name: np.full(mhe.used.shape, np.nan) if f.nis is None else f.nis.copy()
                for name, f in augmented.items()
            },
            information=information_added(ekf.predicted_cov, ekf.cov),
        )
